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
the check. Only the app's stage nodes are checked: the ``hydra`` node (launchers,
callbacks, sweepers) is Hydra's own, instantiated before the app runs.
"""

from __future__ import annotations

import functools
import inspect
import re
from collections.abc import Sequence
from typing import Any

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
    hint = "list its package in trusted_packages=[...] or set trusted_targets=true if you trust this code"
    if not _within(target, packages):
        raise ConfigError(f"is outside the allowed packages ({', '.join(packages)}); {hint}")
    from hydra.utils import get_object

    try:
        found = get_object(target)
    except Exception as err:  # what instantiate would fail on: say it here, once
        raise ConfigError(f"cannot be imported: {' '.join(str(err).split())}") from None
    if not (inspect.isclass(found) or inspect.isfunction(found)):
        raise ConfigError(f"is a {type(found).__name__}, not a class or function; {hint}")
    module = getattr(found, "__module__", None) or "?"
    if not _within(module, packages):
        raise ConfigError(
            f"resolves to {module}.{found.__qualname__}, defined outside the allowed packages "
            f"({', '.join(packages)}); {hint}"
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
