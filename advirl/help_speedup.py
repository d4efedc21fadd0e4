"""A faster ``--help`` for Hydra 1.3: the same text in about 0.9 s instead of 1.5 s here.

Hydra's help lists every config group twice (once for the app's groups, once for its
own), and asks the config loader for each group's options several times; every ask
deep-copies the whole config repository (~11 ms with advirl's schemas), ~80 copies in
all. Within one help request the groups and their options cannot change, so this
memoises the two lookups on their instances for the lifetime of the process. It is
applied only when the command line asks for help (``advirl.__main__``), and skipped if
Hydra's internals have moved; ``tests/test_cli.py`` checks the text is unchanged.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

HELP_FLAGS = ("--help", "-h", "--hydra-help")


def apply_if_asked(argv: Sequence[str]) -> bool:
    """Memoise Hydra's group listings when ``argv`` asks for help; returns whether it did."""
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
