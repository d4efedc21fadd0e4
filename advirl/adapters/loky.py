"""loky's process pool, on which the local launcher runs its workers, checked on joblib 1.6.0
(loky 3.6.0 inside) and loky 3.7.0.

joblib vendors loky as ``joblib.externals.loky``: joblib's own copy, not an API joblib
documents. :func:`loky` returns that copy when it has what the launcher uses, else the
standalone ``loky`` package, which publishes the same names; a launcher with neither
says what to install.
"""

from __future__ import annotations

import functools
import importlib
import logging
from types import ModuleType

log = logging.getLogger(__name__)

#: What the launcher takes from loky.
NAMES = ("ProcessPoolExecutor", "BrokenProcessPool", "wait", "FIRST_COMPLETED", "cpu_count")


def _has_names(name: str) -> ModuleType | None:
    try:
        module = importlib.import_module(name)
    except ImportError:
        return None
    return module if all(hasattr(module, attr) for attr in NAMES) else None


@functools.cache
def loky() -> ModuleType:
    """joblib's loky if it has :data:`NAMES`, else the ``loky`` package (said once)."""
    if (vendored := _has_names("joblib.externals.loky")) is not None:
        return vendored
    if (package := _has_names("loky")) is not None:
        log.warning("advirl: joblib no longer carries loky; the launcher's workers run on the loky package")
        return package
    raise ImportError(
        "advirl's launcher runs its workers on loky, which this joblib no longer carries: pip install loky"
    )
