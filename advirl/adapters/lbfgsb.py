"""scipy's L-BFGS-B, stepped from outside: a generator that yields each point to evaluate.

``scipy.optimize.minimize(method="L-BFGS-B")`` drives scipy's compiled ``setulb`` by
reverse communication: ``setulb`` asks for ``(f, ∇f)`` at a point or reports a finished
iteration, and a Python loop answers. :func:`lbfgsb_steps` is that loop as a generator,
so that many minimisations can run in one thread, their evaluations batched by
:func:`advirl.learners.lockstep.lockstep`, without the cost of a thread each (scipy's
driver and a thread's hand-offs cost more an iteration than a batched evaluation of a
CliffWorld fit).

It makes the same ``setulb`` calls as scipy's driver (``scipy.optimize._lbfgsb_py`` of
scipy 1.17) with the same inputs, including its cache (a point equal to the last
one evaluated is not evaluated again) and its ``maxiter``/``maxfun`` checks, so the
iterates are scipy's bit for bit (``tests/test_learner.py`` compares them).

``setulb`` is scipy's private interface, checked on scipy 1.16 and 1.17 (1.14's takes
other arguments: the public path serves it). Before its first use in a process,
:func:`direct_steps_work` runs a small minimisation both ways and compares them; where
``setulb`` is missing, takes other arguments or makes other iterates, every minimisation
takes the public path instead (:func:`minimize_steps`): the same generator protocol around
``scipy.optimize.minimize`` running in a thread of its own, which gives scipy's own
iterates at the cost of the hand-offs.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
from collections.abc import Callable, Generator

import numpy as np

try:
    from scipy.optimize import _lbfgsb
except ImportError:  # a scipy that moved it: the public path
    _lbfgsb = None

log = logging.getLogger(__name__)

#: ``setulb``'s task codes: evaluate ``(f, g)``, a new iterate, converged.
_FG, _NEW_X, _CONVERGED, _STOP = 3, 1, 4, 5
#: ``task[1]`` when the caller stops it: iteration limit, evaluation limit.
_MAXITER, _MAXFUN = 504, 502
#: Line-search steps per iteration: scipy's default ``maxls``.
_MAX_LINE_SEARCH = 20

#: ``("evaluate", x)`` wants ``(f, ∇f)`` at ``x`` sent back; ``("iterate", x)`` reports a
#: finished iteration and wants nothing (send ``None``).
Request = tuple[str, np.ndarray]


Steps = Generator[Request, tuple[float, np.ndarray] | None, tuple[np.ndarray, int, bool]]


def lbfgsb_steps(
    x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, memory: int, max_iter: int, max_fun: int
) -> Steps:
    """Minimise in the box ``[lower, upper]`` (finite bounds) from ``x0``, with
    ``ftol = gtol = 0``: it stops on ``max_iter`` iterations, ``max_fun`` evaluations, or
    where ``setulb`` can make no progress.

    Returns ``(x, iterations, converged)``, ``converged`` as scipy's ``success``. Through
    ``setulb`` directly where :func:`direct_steps_work`, else through scipy's public driver.
    """
    steps = direct_steps if direct_steps_work() else minimize_steps
    return steps(x0, lower, upper, memory, max_iter, max_fun)


def direct_steps(
    x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, memory: int, max_iter: int, max_fun: int
) -> Steps:
    """:func:`lbfgsb_steps` by calling ``setulb`` itself."""
    assert _lbfgsb is not None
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


class _Abandoned(Exception):
    """The generator was closed before its minimisation ended (its caller had its answer)."""


def minimize_steps(
    x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, memory: int, max_iter: int, max_fun: int
) -> Steps:
    """:func:`lbfgsb_steps` through ``scipy.optimize.minimize``, scipy's public driver of the
    same ``setulb``, run in a thread that hands each request over and waits for its answer."""
    from scipy.optimize import Bounds, minimize

    requests: queue.Queue = queue.Queue(maxsize=1)
    answers: queue.Queue = queue.Queue(maxsize=1)

    def ask(kind: str, x: np.ndarray) -> object:
        requests.put((kind, x.copy()))
        answer = answers.get()
        if answer is _Abandoned:
            raise _Abandoned
        return answer

    def run() -> None:
        options = dict(maxcor=memory, maxiter=max_iter, maxfun=max_fun, ftol=0.0, gtol=0.0, maxls=_MAX_LINE_SEARCH)
        try:
            found = minimize(
                lambda x: ask("evaluate", x),
                np.clip(np.asarray(x0, dtype=np.float64), lower, upper),
                jac=True,
                method="L-BFGS-B",
                bounds=Bounds(lower, upper),
                options=options,
                callback=lambda intermediate_result: ask("iterate", intermediate_result.x),
            )
            requests.put(("done", (found.x, int(found.nit), bool(found.success))))
        except _Abandoned:
            pass
        except BaseException as err:  # handed to the caller's thread
            requests.put(("error", err))

    threading.Thread(target=run, name="advirl-lbfgsb", daemon=True).start()
    try:
        while True:
            kind, payload = requests.get()
            if kind == "done":
                return payload
            if kind == "error":
                raise payload
            answers.put((yield kind, payload))
    finally:  # closed before the end (the caller has its answer): the waiting thread ends
        with contextlib.suppress(queue.Full):
            answers.put_nowait(_Abandoned)


@functools.cache
def direct_steps_work() -> bool:
    """Whether ``setulb`` is the one this module was written against: a small bounded
    minimisation through it makes scipy's public driver's iterates bit for bit. Says once
    why not, where it does not."""
    if _lbfgsb is None:
        log.warning("advirl: scipy has no optimize._lbfgsb; the learner runs scipy's L-BFGS-B one thread a fit")
        return False
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(6, 6))
    H, b = Q @ Q.T / 6 + np.eye(6), rng.normal(size=6) * 3

    def f(w: np.ndarray) -> tuple[float, np.ndarray]:
        return float(0.5 * w @ H @ w - b @ w), H @ w - b

    try:
        ours = _drive(direct_steps(np.zeros(6), np.full(6, -1.0), np.full(6, 1.0), 5, 30, 60), f)
    except Exception as err:  # another signature, or another protocol
        log.warning(
            "advirl: scipy's setulb is not the one of scipy 1.17 (%s); the learner runs scipy's "
            "L-BFGS-B one thread a fit",
            err,
        )
        return False
    public = _drive(minimize_steps(np.zeros(6), np.full(6, -1.0), np.full(6, 1.0), 5, 30, 60), f)
    if not (np.array_equal(ours[0], public[0]) and ours[1:] == public[1:]):
        log.warning(
            "advirl: stepping scipy's setulb no longer makes scipy's iterates; the learner runs "
            "scipy's L-BFGS-B one thread a fit"
        )
        return False
    return True


def _drive(steps: Steps, f: Callable[[np.ndarray], tuple[float, np.ndarray]]) -> tuple[np.ndarray, int, bool]:
    """Run ``steps`` to its end on ``f``; its result."""
    request = next(steps)
    try:
        while True:
            kind, x = request
            request = steps.send(f(x) if kind == "evaluate" else None)
    except StopIteration as done:
        return done.value
