"""Where advirl keeps files of its own outside a project: the user's cache folder."""

from __future__ import annotations

import os
from pathlib import Path


def user_cache() -> Path:
    """advirl's folder in the user's cache (``$XDG_CACHE_HOME/advirl``, else ``~/.cache/advirl``),
    for what one machine can share between projects: an empty MLflow store, library links."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "advirl"
