"""Which sparse LDLᵀ factorisation Clarabel's interior point uses for its KKT systems.

Clarabel factorises a KKT matrix at every iteration, and on large occupancy programs that
factorisation is the solve (at N = 48, 73% of it). Its default, QDLDL, orders the matrix by
approximate minimum degree. An occupancy program is a grid in space and time whose
feature rows tie every time step of a state together, and that ordering fills it badly.
MKL's Pardiso orders by nested dissection (METIS). On one thread it solves the same programs
2.3–3.3× faster: the first restricted program of the open grid at N = 48 (44k variables) in
4.1 s against 9.3 s, and at N = 64 (78k) in 11 s against 36 s. On small programs its set-up
costs more than it saves: Four Rooms' largest restricted program (17k) took 1.3 s against
0.9 s. So Pardiso factorises programs of at least :data:`PARDISO_MIN_VARS` variables where
MKL is installed (the ``scale`` extra, the ``mkl`` wheel), and QDLDL everything else;
``attacker.solver_options.direct_solve_method`` overrides the choice.

Pardiso runs on one thread, so its answers do not depend on how many cores a process was
given (as for the BLAS, :func:`advirl.experiment.single_threaded_blas`).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import sys
import uuid
from pathlib import Path
from typing import Any

from advirl.folders import user_cache

#: Programs with at least this many variables are factorised by Pardiso, where it is installed.
#: Above Four Rooms' whole program (35k), so the thesis' worlds solve as they always have.
PARDISO_MIN_VARS = 40_000
#: ``MKL_DOMAIN_PARDISO`` in MKL's threading API.
_PARDISO_DOMAIN = 4


def direct_solve_method(n_vars: int) -> str:
    """Clarabel's ``direct_solve_method`` for a program of ``n_vars`` variables."""
    return "mkl" if n_vars >= PARDISO_MIN_VARS and pardiso_available() else "qdldl"


def clarabel_options(solver: str, options: dict[str, Any], n_vars: int) -> dict[str, Any]:
    """``options`` with Clarabel's KKT solver chosen for ``n_vars`` variables, unless set there.

    Raises:
        ValueError: ``direct_solve_method="mkl"`` asked for where Pardiso does not load.
    """
    if solver != "CLARABEL":
        return options
    if "direct_solve_method" not in options:
        return {"direct_solve_method": direct_solve_method(n_vars), **options}
    check_options(solver, options)  # in this process too: Clarabel finds MKL only once it is set up
    return options


def check_options(solver: str, options: dict[str, Any]) -> None:
    """Raise ``ValueError`` if ``options`` ask Clarabel for Pardiso and it does not load here."""
    if solver == "CLARABEL" and options.get("direct_solve_method") == "mkl" and not pardiso_available():
        raise ValueError(
            "attacker.solver_options.direct_solve_method=mkl: MKL's Pardiso does not load here; "
            "install the `scale` extra (pip install -e '.[scale]', x86-64 Linux) or leave the option unset"
        )


@functools.cache
def pardiso_available() -> bool:
    """Whether Clarabel can factorise with MKL's Pardiso in this process.

    Clarabel loads ``libmkl_rt.so`` by that name from ``MKL_PARDISO_PATH``, where the ``mkl``
    wheel installs only a versioned ``libmkl_rt.so.N`` in ``<prefix>/lib``. This loads that
    library (so that MKL finds its other libraries next to it), links the name Clarabel looks
    for to it in the user's cache folder, and sets Pardiso to one thread before its first use.
    """
    runtime = _mkl_runtime()
    if runtime is None:
        return False
    try:
        mkl = ctypes.CDLL(str(runtime), mode=ctypes.RTLD_GLOBAL)
        mkl.MKL_Domain_Set_Num_Threads(1, _PARDISO_DOMAIN)
    except (OSError, AttributeError):
        return False
    os.environ["MKL_PARDISO_PATH"] = str(_linked(runtime))
    return _solves()


def _mkl_runtime() -> Path | None:
    """The newest ``libmkl_rt.so.N`` in this environment's ``lib`` folder, if any."""
    found = sorted(Path(sys.prefix, "lib").glob("libmkl_rt.so.*"), key=lambda p: p.name)
    return found[-1] if found else None


def _linked(runtime: Path) -> Path:
    """A folder whose ``libmkl_rt.so`` is a link to ``runtime``."""
    folder = user_cache() / f"mkl-{hashlib.sha256(str(runtime).encode()).hexdigest()[:12]}"
    link = folder / "libmkl_rt.so"
    if not (link.exists() and link.resolve() == runtime.resolve()):
        folder.mkdir(parents=True, exist_ok=True)
        scratch = folder / f".{uuid.uuid4().hex}"
        scratch.symlink_to(runtime)
        os.replace(scratch, link)  # atomic: a racing process finds one link or the other
    return folder


def _solves() -> bool:
    """Whether Clarabel solves ``min x s.t. x >= 1`` through Pardiso."""
    import clarabel
    import numpy as np
    import scipy.sparse as sp

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.direct_solve_method = "mkl"
    try:
        solution = clarabel.DefaultSolver(
            sp.csc_matrix((1, 1)),
            np.ones(1),
            sp.csc_matrix(-np.ones((1, 1))),
            -np.ones(1),
            [clarabel.NonnegativeConeT(1)],
            settings,
        ).solve()
    except Exception:  # Clarabel raises a bare Exception when the library does not load
        return False
    return str(solution.status) == "Solved"
