"""User-defined worlds that go wrong: transition rows that do not sum to one (the error
catalogue), and a world whose builder kills its process (the fault tests)."""

import os
import signal
import time

import numpy as np

from advirl.envs import cliffworld
from advirl.mdp import TabularMDP


def leaky(horizon: int = 3) -> TabularMDP:
    P = np.full((2, 2, 2), 0.5)
    P[1, 0] = [0.5, 0.4]
    return TabularMDP(P, np.array([1.0, 0.0]), horizon, np.eye(2), np.array([0.0, 1.0]))


def mortal_cliffworld(
    seed: int,
    dies_at: list[int],
    once: str | None = None,
    horizon: int = 10,
    gate: str | None = None,
    gate_at: list[int] | None = None,
) -> TabularMDP:
    """CliffWorld, but the process that builds it for a seed in ``dies_at`` is SIGKILLed, as
    the OOM killer would: once, if ``once`` names a file (deleted as it dies). With ``gate``,
    the builder first waits until that file exists, for the seeds in ``gate_at`` (all if
    ``None``): a sweep held mid-way, for a test."""
    if gate is not None and (gate_at is None or seed in gate_at):
        deadline = time.monotonic() + 120
        while not os.path.exists(gate) and time.monotonic() < deadline:
            time.sleep(0.05)
    if seed in dies_at and (once is None or os.path.exists(once)):
        if once is not None:
            os.remove(once)
        os.kill(os.getpid(), signal.SIGKILL)
    return cliffworld(horizon=horizon)
