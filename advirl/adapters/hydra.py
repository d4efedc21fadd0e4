"""Hydra's private API, checked on hydra-core 1.3.8, and its public fallbacks.

* :func:`apply_overrides`: ``ConfigLoaderImpl._apply_overrides_to_config``, the function
  Hydra's composition ends with, which lets a worker derive a job's config from its
  signature's composition in a small share of the time a full composition takes
  (:class:`advirl.tasks.Composer`). Without it (:data:`CAN_DERIVE` false) every job is
  composed in full by the config loader's public ``load_sweep_config``: the same config,
  slower.
* :func:`basic_sweeper`: Hydra's basic sweeper, whose batch validation advirl's sweeper
  narrows to one job a batch. Without it, :class:`PublicSweeper`, the same cartesian
  product of the sweep's overrides built on Hydra's public sweeper and override-parser
  interfaces.
* :func:`check_before_instantiating`: ``hydra._internal.callbacks.Callbacks``, which
  instantiates the composed config's callbacks, the first code a config names that Hydra
  runs, is wrapped so that a check of the config runs first. Without it, the check runs
  where advirl first sees the config (the app's task function, the sweep's multirun-start
  callback): after the callbacks' constructors, before anything else they or the launcher do.
* :func:`memoise_help`: the two lookups Hydra's ``--help`` repeats ~80 times
  (``Hydra.list_all_config_groups``, ``ConfigLoaderImpl.get_group_options``), memoised for
  one help request; where they have moved, help is just slower.
* :func:`hide_groups`: ``Hydra.list_all_config_groups`` leaves out the groups that hold
  advirl's schemas (no member of any group), so ``--help`` lists only real members; where
  it has moved, help lists the schemas' groups too.
"""

from __future__ import annotations

import inspect
import itertools
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.plugins.sweeper import Sweeper
from omegaconf import OmegaConf

log = logging.getLogger(__name__)

_apply: Any
try:
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    _apply = ConfigLoaderImpl._apply_overrides_to_config
except (ImportError, AttributeError):  # moved: compose every job in full
    _apply = None


def _derives() -> bool:
    """Whether the private function still applies a plain override as Hydra does (checked on
    a small config: a value changed, a dict merged)."""
    if _apply is None:
        return False
    try:
        cfg = OmegaConf.create({"a": 1, "b": {"x": 1}})
        parser = OverridesParser.create()
        _apply([parser.parse_override("a=2"), parser.parse_override("b={y:2}")], cfg)
        return OmegaConf.to_container(cfg) == {"a": 2, "b": {"x": 1, "y": 2}}
    except Exception:
        return False


#: Whether a job's config can be derived from its signature's (else it is composed in full).
CAN_DERIVE = _derives()
if not CAN_DERIVE:
    log.warning("advirl: Hydra's override code is not the one of hydra-core 1.3.8; every job is composed in full")


def apply_overrides(overrides: list[Override], cfg: Any) -> None:
    """Apply parsed plain overrides to ``cfg`` in place, as Hydra's composition does."""
    assert _apply is not None, "apply_overrides needs CAN_DERIVE"
    _apply(overrides, cfg)


class PublicSweeper(Sweeper):
    """Hydra's basic sweeper through public interfaces only: the cartesian product of the
    discrete sweeps of the command line (``a=1,2 b=range(3)``), in batches of
    ``max_batch_size`` jobs, each batch validated, saved as ``multirun.yaml``, then launched."""

    def __init__(self, max_batch_size: Optional[int] = None, params: Optional[dict[str, str]] = None) -> None:  # noqa: UP045
        self.max_batch_size, self.params = max_batch_size, params or {}
        self.config: Any = None
        self.hydra_context: Any = None
        self.launcher: Any = None

    def setup(self, *, hydra_context: Any, task_function: Any, config: Any) -> None:
        from hydra.core.plugins import Plugins

        self.hydra_context, self.config = hydra_context, config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    @staticmethod
    def job_overrides(arguments: Sequence[str], config_loader: Any = None) -> list[list[str]]:
        """Every job's overrides: one value of each sweep, in the command's key order."""
        parsed = OverridesParser.create(config_loader=config_loader).parse_overrides(list(arguments))
        choices: dict[str, list[str]] = {}
        for override in parsed:
            key = override.get_key_element()
            if override.is_sweep_override():
                if not override.is_discrete_sweep():
                    raise ValueError(f"{override.input_line}: only discrete sweeps (a=1,2 or range()) are supported")
                choices[key] = [f"{key}={value}" for value in override.sweep_string_iterator()]
            else:
                choices[key] = [f"{key}={override.get_value_element_as_str()}"]
        return [list(job) for job in itertools.product(*choices.values())]

    def sweep(self, arguments: list[str]) -> Any:
        jobs = self.job_overrides(
            [*(f"{k}={v}" for k, v in self.params.items()), *arguments], self.hydra_context.config_loader
        )
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        size = self.max_batch_size if self.max_batch_size and self.max_batch_size > 0 else max(len(jobs), 1)
        returns, initial = [], 0
        for start in range(0, len(jobs), size):
            batch = jobs[start : start + size]
            self.validate_batch_is_legal(batch)
            returns.append(self.launcher.launch(batch, initial_job_idx=initial))
            initial += len(batch)
        return returns


@dataclass
class PublicSweeperConf:
    _target_: str = "advirl.adapters.hydra.PublicSweeper"
    max_batch_size: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads Optional)
    params: Optional[dict[str, str]] = None  # noqa: UP045


def basic_sweeper() -> tuple[type, type]:
    """Hydra's basic sweeper and its config, or :class:`PublicSweeper` where it has moved.
    Imported only here, by advirl's sweeper plugin as Hydra's plugin scan loads it: the scan
    executes Hydra's own plugin modules afresh, so a copy imported before it would be stale."""
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper, BasicSweeperConf
    except ImportError:
        log.warning("advirl: Hydra's basic sweeper has moved; sweeps use advirl's public one")
        return PublicSweeper, PublicSweeperConf
    return BasicSweeper, BasicSweeperConf


HELP_FLAGS = ("--help", "-h", "--hydra-help")


def memoise_help(argv: Sequence[str]) -> bool:
    """Memoise Hydra's group listings for a help request: the same text, sooner (every
    lookup deep-copies the config repository with advirl's schemas, and a help makes some
    80 of them: docs/performance.md, "Answering from the shell"). Within one request the groups and their options
    cannot change. Returns whether it did (only when ``argv`` asks for help, and only where
    Hydra's internals are where hydra-core 1.3.8 has them; ``tests/test_cli.py`` checks the
    text is Hydra's own)."""
    if not any(flag in argv for flag in HELP_FLAGS):
        return False
    try:
        from hydra._internal.config_loader_impl import ConfigLoaderImpl
        from hydra._internal.hydra import Hydra
    except ImportError:
        return False
    if not (hasattr(Hydra, "list_all_config_groups") and hasattr(ConfigLoaderImpl, "get_group_options")):
        return False
    Hydra.list_all_config_groups = _memoised(Hydra.list_all_config_groups, "_advirl_groups")  # type: ignore[method-assign]
    ConfigLoaderImpl.get_group_options = _memoised(ConfigLoaderImpl.get_group_options, "_advirl_options")  # type: ignore[method-assign]
    return True


def hide_groups(prefix: str) -> bool:
    """Leave the config groups ``prefix`` and ``prefix/…`` out of Hydra's listing of groups
    (``--help``). Returns whether it did (only where Hydra's internals are where hydra-core
    1.3.8 has them)."""
    try:
        from hydra._internal.hydra import Hydra
    except ImportError:
        return False
    listing = getattr(Hydra, "list_all_config_groups", None)
    if listing is None or getattr(listing, "_advirl_hidden", None) == prefix:
        return listing is not None

    def shown(self: Any, parent: str = "") -> Sequence[str]:
        if parent == prefix or parent.startswith(prefix + "/"):  # not walked at all: no lookups spent on it
            return []
        return [g for g in listing(self, parent) if g != prefix and not g.startswith(prefix + "/")]

    shown._advirl_hidden = prefix  # type: ignore[attr-defined]
    Hydra.list_all_config_groups = shown  # type: ignore[method-assign]
    return True


def _memoised(method: Any, slot: str) -> Any:
    signature = inspect.signature(method)

    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        memo = self.__dict__.setdefault(slot, {})
        # One key per query however it is spelt: defaults filled in, lists as tuples.
        bound = signature.bind(self, *args, **kwargs)
        bound.apply_defaults()
        key = tuple(tuple(v) if isinstance(v, list) else v for k, v in bound.arguments.items() if k != "self")
        if key not in memo:
            memo[key] = method(self, *args, **kwargs)
        return memo[key]

    return wrapper


def check_before_instantiating(check: Callable[[Any], None]) -> bool:
    """Have ``check(config)`` run on each composed config (its ``hydra`` node included) before
    Hydra instantiates its callbacks (and so before its sweeper and launcher). Returns whether
    the hook is in place: only where Hydra's ``Callbacks`` is where hydra-core 1.3.8 has it."""
    try:
        from hydra._internal.callbacks import Callbacks
    except ImportError:
        return False
    original = Callbacks.__init__
    if getattr(original, "_advirl_check", None) is check:
        return True

    def checked(self: Any, config: Any = None) -> None:
        if config is not None:
            check(config)
        original(self, config)

    checked._advirl_check = check  # type: ignore[attr-defined]
    Callbacks.__init__ = checked  # type: ignore[method-assign]
    return True
