"""Several independent minimisations in lockstep, their objectives evaluated as one batch.

A MaxEnt fit spends its time in soft value iteration, and numpy's per-call overhead makes
a batch of ``K`` rewards cost little more than one (:func:`advirl.planning.soft_models`).
Each minimisation here runs scipy's own optimiser, unchanged, in a thread of its own; its
objective hands the point to the coordinator and waits. When every live run is waiting,
the coordinator evaluates all their points in one call and hands back the answers.

A run sees exactly the values it would see alone (the batch is column-wise exact), so its
iterates, its stopping point and its result do not depend on which runs share its batch.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: ``evaluate(indices, points)``: the answer for each row of ``points`` (run ``indices[i]``),
#: or the exception that run should raise.
Evaluate = Callable[[list[int], np.ndarray], Sequence[Any]]
#: ``run(objective)``: one whole minimisation, calling ``objective(x)`` for each point.
Run = Callable[[Callable[[np.ndarray], Any]], Any]


def _raise_or_return(answer: Any) -> Any:
    if isinstance(answer, BaseException):
        raise answer
    return answer


def lockstep(runs: Sequence[Run], evaluate: Evaluate) -> list[Any]:
    """Run every ``runs[i]``; returns each one's result, or the exception it raised."""
    if len(runs) == 1:  # no threads for a batch of one
        try:
            return [runs[0](lambda x: _raise_or_return(evaluate([0], np.asarray(x, dtype=float)[None])[0]))]
        except Exception as err:
            return [err]

    # Each run signals once per request and once when it ends; the coordinator wakes only
    # the runs it answers (a shared condition would wake every run on every answer).
    signals = threading.Semaphore(0)
    answered = [threading.Event() for _ in runs]
    pending: dict[int, np.ndarray] = {}
    answers: dict[int, Any] = {}
    results: list[Any] = [None] * len(runs)

    def objective(i: int) -> Callable[[np.ndarray], Any]:
        def ask(x: np.ndarray) -> Any:
            pending[i] = np.array(x, dtype=float)
            signals.release()
            answered[i].wait()
            answered[i].clear()
            return _raise_or_return(answers.pop(i))

        return ask

    def work(i: int) -> None:
        try:
            results[i] = runs[i](objective(i))
        except Exception as err:
            results[i] = err
        finally:
            signals.release()

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(len(runs))]
    for thread in threads:
        thread.start()
    live = len(runs)
    while live:
        for _ in range(live):  # every live run has asked or ended
            signals.acquire()
        indices = sorted(pending)
        if not indices:
            break
        points = np.stack([pending.pop(i) for i in indices])
        try:
            found = list(evaluate(indices, points))
        except Exception as err:  # every run in this batch sees the failure
            found = [err] * len(indices)
        for i, answer in zip(indices, found, strict=True):
            answers[i] = answer
            answered[i].set()
        live = len(indices)
    for thread in threads:
        thread.join()
    return results
