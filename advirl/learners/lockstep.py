"""Several independent minimisations in lockstep, their objectives evaluated as one batch.

A MaxEnt fit spends its time in soft value iteration, and numpy's per-call overhead makes
a batch of ``K`` rewards cost little more than one (:func:`advirl.planning.soft_partitions`).
Each minimisation here is a generator that yields the point it needs evaluated and is
sent the answer (scipy's L-BFGS-B stepped from outside, :mod:`advirl.adapters.lbfgsb`,
or a gradient loop). The coordinator advances every live run to its next request,
evaluates all their points in one call and sends each its answer, all in one thread.

A run sees exactly the values it would see alone (the batch is column-wise exact), so its
iterates, its stopping point and its result do not depend on which runs share its batch.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Generator, Sequence
from typing import Any

import numpy as np

#: ``evaluate(indices, points)``: the answer for each row of ``points`` (run ``indices[i]``),
#: or the exception that run should raise.
Evaluate = Callable[[list[int], np.ndarray], Sequence[Any]]
#: One whole minimisation: yields each point, is sent its answer, returns its result.
Run = Generator[np.ndarray, Any, Any]


def lockstep(runs: Sequence[Run], evaluate: Evaluate) -> list[Any]:
    """Run every ``runs[i]`` to its end; returns each one's result, or the exception it raised."""
    results: list[Any] = [None] * len(runs)
    pending: dict[int, np.ndarray] = {}

    def advance(i: int, step: Callable[[], np.ndarray]) -> None:
        try:
            pending[i] = np.asarray(step(), dtype=float)
        except StopIteration as done:
            results[i] = done.value
        except Exception as err:
            results[i] = err

    for i, run in enumerate(runs):
        advance(i, run.__next__)
    while pending:
        indices = sorted(pending)
        points = np.stack([pending.pop(i) for i in indices])
        try:
            found = list(evaluate(indices, points))
        except Exception as err:  # every run in this batch sees the failure
            found = [err] * len(indices)
        for i, answer in zip(indices, found, strict=True):
            reply = runs[i].throw if isinstance(answer, BaseException) else runs[i].send
            advance(i, functools.partial(reply, answer))
    return results
