"""scipy's L-BFGS-B, stepped from outside: a generator that yields each point to evaluate.

``scipy.optimize.minimize(method="L-BFGS-B")`` drives scipy's compiled ``setulb`` by
reverse communication: ``setulb`` asks for ``(f, ∇f)`` at a point or reports a finished
iteration, and a Python loop answers. :func:`lbfgsb_steps` is that loop as a generator,
so that many minimisations can run in one thread, their evaluations batched by
:func:`advirl.learners.lockstep.lockstep`, without the cost of a thread each (scipy's
driver and a thread's hand-offs cost ~0.5 ms an iteration, more than a batched
evaluation of a CliffWorld fit).

It makes the same ``setulb`` calls as scipy's driver (``scipy.optimize._lbfgsb_py`` of
scipy 1.17) with the same inputs, including its cache (a point equal to the last
one evaluated is not evaluated again) and its ``maxiter``/``maxfun`` checks, so the
iterates are scipy's bit for bit (``tests/test_learner.py`` compares them). ``setulb`` is
scipy's private interface: pyproject pins the scipy release this was checked against.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
from scipy.optimize import _lbfgsb

#: ``setulb``'s task codes: evaluate ``(f, g)``, a new iterate, converged.
_FG, _NEW_X, _CONVERGED, _STOP = 3, 1, 4, 5
#: ``task[1]`` when the caller stops it: iteration limit, evaluation limit.
_MAXITER, _MAXFUN = 504, 502
#: Line-search steps per iteration: scipy's default ``maxls``.
_MAX_LINE_SEARCH = 20

#: ``("evaluate", x)`` wants ``(f, ∇f)`` at ``x`` sent back; ``("iterate", x)`` reports a
#: finished iteration and wants nothing (send ``None``).
Request = tuple[str, np.ndarray]


def lbfgsb_steps(
    x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, memory: int, max_iter: int, max_fun: int
) -> Generator[Request, tuple[float, np.ndarray] | None, tuple[np.ndarray, int, bool]]:
    """Minimise in the box ``[lower, upper]`` (finite bounds) from ``x0``, with
    ``ftol = gtol = 0``: it stops on ``max_iter`` iterations, ``max_fun`` evaluations, or
    where ``setulb`` can make no progress.

    Returns ``(x, iterations, converged)``, ``converged`` as scipy's ``success``.
    """
    n = len(x0)
    x = np.clip(np.asarray(x0, dtype=np.float64), lower, upper)
    low = np.asarray(lower, dtype=np.float64)
    up = np.asarray(upper, dtype=np.float64)
    nbd = np.full(n, 2, dtype=np.int32)  # bounded on both sides
    wa = np.zeros(2 * memory * n + 5 * n + 11 * memory * memory + 8 * memory, np.float64)
    iwa = np.zeros(3 * n, dtype=np.int32)
    task, ln_task = np.zeros(2, dtype=np.int32), np.zeros(2, dtype=np.int32)
    lsave, isave, dsave = np.zeros(4, dtype=np.int32), np.zeros(44, dtype=np.int32), np.zeros(29, np.float64)

    # scipy evaluates at x0 when it sets up, then only at a point unlike the last one; its
    # loop starts setulb from f = 0, g = 0 and hands it a fresh copy of g every call.
    last = x.copy()
    answer = yield "evaluate", last.copy()
    assert answer is not None
    cached_f, cached_g = answer
    evaluations, iterations = 1, 0
    f: float | np.ndarray = np.array(0.0)
    g = np.zeros(n)
    while True:
        g = np.asarray(g).astype(np.float64)
        _lbfgsb.setulb(
            memory, x, low, up, nbd, f, g, 0.0, 0.0, wa, iwa, task, lsave, isave, dsave, _MAX_LINE_SEARCH, ln_task
        )
        if task[0] == _FG:
            if not np.array_equal(x, last):
                last = x.copy()
                answer = yield "evaluate", last.copy()
                assert answer is not None
                cached_f, cached_g = answer
                evaluations += 1
            f, g = cached_f, cached_g
        elif task[0] == _NEW_X:
            iterations += 1
            yield "iterate", x.copy()
            if iterations >= max_iter:
                task[:] = _STOP, _MAXITER
            elif evaluations > max_fun:
                task[:] = _STOP, _MAXFUN
        else:
            return x, iterations, bool(task[0] == _CONVERGED)
