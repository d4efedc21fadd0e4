"""What code produced a number: a fingerprint for cache and resume keys, a version for people.

:func:`code_fingerprint` hashes the source of the ``advirl`` package and its Hydra
plugins (every ``.py`` file and packaged layout, by relative path and content) and the
versions of the numerical libraries whose answers a point depends on. Any edit to the
code, committed or not, changes it; a commit that touches only documentation does not.
:func:`code_version` is the readable form logged as a tag: the package version, the git
commit of the source tree and ``.dirty`` when it has uncommitted changes.

Pure standard library: importing this module costs nothing.
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys
from collections.abc import Iterable
from functools import lru_cache
from importlib import metadata
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
#: advirl's Hydra plugins, whose source determines results too.
PLUGINS = ("hydra_plugins.advirl_launcher", "hydra_plugins.advirl_sweeper")
SOURCE_SUFFIXES = (".py", ".txt")
#: Libraries whose versions can change a point's numbers.
NUMERICAL_LIBRARIES = ("numpy", "scipy", "cvxpy", "clarabel", "mkl")  # mkl: Clarabel's Pardiso (attackers/kkt.py)


def _version(distribution: str) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "absent"


def source_fingerprint(roots: Iterable[Path]) -> str:
    """SHA-256 over the relative path and bytes of every source file below ``roots``."""
    h = hashlib.sha256()
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        files = sorted(p for p in root.rglob("*") if p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts)
        for path in files:
            h.update(f"{root.name}/{path.relative_to(root).as_posix()}\0".encode())
            h.update(path.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


def source_dirs() -> tuple[Path, ...]:
    """The source trees whose content determines results: the package and its two Hydra
    plugins (not the whole ``hydra_plugins`` folder, which other packages' plugins share
    once installed), found without importing them."""
    plugins = (importlib.util.find_spec(name) for name in PLUGINS)
    return (PACKAGE_DIR, *(Path(p) for spec in plugins if spec for p in spec.submodule_search_locations or ()))


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """16 hex digits naming this process's code: advirl's source and the numerical libraries' versions."""
    h = hashlib.sha256(source_fingerprint(source_dirs()).encode())
    for name in ("advirl", *NUMERICAL_LIBRARIES):
        h.update(f"{name}={_version(name)}\0".encode())
    return h.hexdigest()[:16]


@lru_cache(maxsize=16)
def packages_fingerprint(packages: tuple[str, ...]) -> str:
    """16 hex digits naming the source of the packages a config trusts (``trusted_packages``:
    a user's own worlds, attackers, learners), so that an edit there re-runs its points too;
    empty for none, which leaves every other point's hash as it was."""
    if not packages:
        return ""
    h = hashlib.sha256()
    for name in packages:
        spec = importlib.util.find_spec(name)
        if spec is None:
            raise ModuleNotFoundError(f"trusted_packages: no package named {name!r} is installed")
        if spec.submodule_search_locations:  # a package: its source trees
            h.update(source_fingerprint(Path(p) for p in spec.submodule_search_locations).encode())
        elif spec.origin and Path(spec.origin).is_file():  # a single module: its file
            h.update(Path(spec.origin).read_bytes())
        else:  # built into the interpreter (frozen, builtin): the interpreter's version names it
            h.update(f"{name}:{spec.origin}:{sys.version}".encode())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def code_version() -> str:
    """``<version>+g<commit>[.dirty]`` of the source tree, or ``<version>`` outside a git checkout."""
    version = _version("advirl")

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=PACKAGE_DIR, capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "--short=12", "HEAD")
    if not commit:
        return version
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", str(PACKAGE_DIR))
    return f"{version}+g{commit}{'.dirty' if dirty else ''}"
