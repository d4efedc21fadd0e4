"""Which ``_target_`` a config may name: classes and functions defined in allowed packages.

Hydra's ``instantiate`` imports and calls whatever a ``_target_`` names, and it finds
the object by attribute path: ``advirl.records.shutil.copyfile`` is :func:`shutil.copyfile`,
reached through the ``shutil`` that ``advirl.records`` imported. So a prefix test of the
string is no check. A target is allowed only if

1. its first component is an allowed package (checked on the string, before anything is
   imported: naming a module is enough to run its code), and
2. the object it resolves to, by the same lookup ``instantiate`` uses
   (:func:`hydra.utils.get_object`), is a class or a Python function whose
   ``__module__`` lies in an allowed package: *defined* there, not merely reachable.

The allowed packages are ``advirl`` and those listed in ``trusted_packages`` (a user's
own package of worlds, attackers, learners or defences). ``trusted_targets=true`` lifts
the check. Both are honoured from the command line only: a config file, a preset among
them, may not trust its own code (:func:`check_config_code`).

The ``hydra`` node names code too: its callbacks, its launcher and its sweeper, which Hydra
instantiates before the app runs. :func:`check_config_code` checks their targets by the
same rule, with Hydra's own packages (``hydra``, and the ``hydra_plugins`` namespace, whose
installed modules Hydra imports at every start anyway) allowed besides; ``advirl.__main__``
runs it before Hydra instantiates any of them (:func:`advirl.adapters.hydra.check_before_instantiating`).
"""

from __future__ import annotations

import functools
import inspect
import re
from collections.abc import Sequence
from typing import Any

from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from advirl.errors import ConfigError

#: The package whose targets are always allowed.
OWN_PACKAGE = "advirl"
_PACKAGE_NAME = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


def allowed_packages(trusted_packages: Sequence[str]) -> tuple[str, ...]:
    """``advirl`` and the listed packages, each checked to be a dotted Python name."""
    if isinstance(trusted_packages, str):
        trusted_packages = [trusted_packages]
    for name in trusted_packages:
        if not isinstance(name, str) or not _PACKAGE_NAME.match(name):
            raise ConfigError(
                f"trusted_packages: {name!r} is not a package name; "
                "list importable names, e.g. trusted_packages=[mypkg]"
            )
    return (OWN_PACKAGE, *trusted_packages)


def _within(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


@functools.cache
def check_target(target: str, packages: tuple[str, ...]) -> None:
    """Raise :class:`~advirl.errors.ConfigError` unless ``target`` names a class or function
    defined in ``packages`` (module docstring)."""

    def trust(module: str) -> str:  # what would let it run: its own top-level package
        return f"if you trust that code, add trusted_packages=[{module.split('.')[0]}] (or trusted_targets=true)"

    if not _within(target, packages):
        raise ConfigError(f"is outside the allowed packages ({', '.join(packages)}); {trust(target)}")
    from hydra.utils import get_object

    try:
        found = get_object(target)
    except Exception as err:  # what instantiate would fail on: say it here, once
        raise ConfigError(f"cannot be imported: {' '.join(str(err).split())}") from None
    if not (inspect.isclass(found) or inspect.isfunction(found)):
        raise ConfigError(
            f"is a {type(found).__name__}, not a class or function: name a stage's class or builder, as "
            "advirl's config members do (python -m advirl --help lists them); only trusted_targets=true, "
            "which turns this check off, would run it"
        )
    module = getattr(found, "__module__", None) or "?"
    if not _within(module, packages):
        raise ConfigError(
            f"resolves to {module}.{found.__qualname__}, defined outside the allowed packages "
            f"({', '.join(packages)}); {trust(module)}"
        )


def check_targets(tree: Any, trusted: bool, trusted_packages: Sequence[str] = (), path: str = "") -> None:
    """Check every ``_target_`` in a resolved config (plain containers), naming its key."""
    if trusted:
        return
    packages = allowed_packages(trusted_packages)
    _walk(tree, packages, path)


def _walk(tree: Any, packages: tuple[str, ...], path: str) -> None:
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, value in items:
        if key == "_target_" and isinstance(tree, dict):
            try:
                check_target(str(value), packages)
            except ConfigError as err:
                raise ConfigError(f"{path}_target_={value!r} {err}") from None
        else:
            _walk(value, packages, f"{path}{key}.")


#: The settings that lift the check, and their defaults: honoured from the command line only.
TRUST = {"trusted_targets": False, "trusted_packages": []}
#: Packages whose classes the ``hydra`` node may name besides the allowed ones.
HYDRA_PACKAGES = ("hydra", "hydra_plugins")


def typed_keys(task_overrides: Sequence[str]) -> set[str]:
    """The keys the command line's overrides set (``+``, ``++`` and sweeps included)."""
    parser = OverridesParser.create()
    return {parser.parse_override(override).key_or_group for override in task_overrides}


def check_config_code(config: DictConfig) -> None:
    """Refuse a composed config (its ``hydra`` node included) that trusts code without the
    command line saying so, or whose ``hydra`` node names code outside the allowed packages
    (module docstring).

    Raises:
        ConfigError: ``trusted_targets`` or ``trusted_packages`` set by a config file (or a
            preset's sweep), or a ``_target_`` of ``hydra.callbacks``, ``hydra.launcher`` or
            ``hydra.sweeper`` that the rule refuses, naming its key.
    """
    typed = typed_keys(list(OmegaConf.select(config, "hydra.overrides.task", default=[]) or []))
    swept = OmegaConf.select(config, "hydra.sweeper.params", default=None) or {}
    for key, default in TRUST.items():
        value = OmegaConf.to_container(config[key]) if OmegaConf.is_config(config.get(key)) else config.get(key)
        if key not in typed and (value not in (default, None) or key in swept):
            raise ConfigError(
                f"{key}={swept.get(key, value)} is set by a config file, which may not trust "
                f"its own code; pass {key}=... on the command line if you trust it"
            )
    if config.get("trusted_targets"):
        return
    packages = (*allowed_packages(list(config.get("trusted_packages") or ())), *HYDRA_PACKAGES)
    nodes = {
        "callbacks": OmegaConf.select(config, "hydra.callbacks", default=None) or {},
        "launcher": OmegaConf.select(config, "hydra.launcher", default=None) or {},
        "sweeper": OmegaConf.select(config, "hydra.sweeper", default=None) or {},
    }
    tree = OmegaConf.to_container(OmegaConf.create(nodes), resolve=False)
    _walk(tree, packages, "hydra.")
