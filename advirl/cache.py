"""The on-disk cache of a point's δ-free parts (expert data and attack, clean references),
keyed on the code too.

``joblib.Memory`` keys a call on its arguments and on the source of the cached function
only, not on the functions it calls: after an edit to, say, the sampler, it would keep
serving the old demonstrations. Each code fingerprint therefore gets its own cache
folder, ``<cache dir>/<code fingerprint>``: any edit to advirl's source (or a new
numerical library) starts from an empty cache, and unchanged code finds its entries.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from advirl.provenance import code_fingerprint


def cached(function: Callable, cache_dir: str | Path, code: str | None = None) -> Any:
    """``function`` (e.g. :func:`advirl.experiment.demonstrations`) behind a ``joblib.Memory``
    in ``cache_dir/<code>``.

    ``code`` defaults to this process's :func:`~advirl.provenance.code_fingerprint`.
    The returned function is a joblib ``MemorizedFunc`` (it has ``check_call_in_cache``).
    """
    import joblib

    folder = Path(cache_dir) / (code or code_fingerprint())
    return joblib.Memory(folder, verbose=0).cache(function)
