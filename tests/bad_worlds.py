"""A user-defined world whose transition rows do not sum to one (for the error catalogue)."""

import numpy as np

from advirl.mdp import TabularMDP


def leaky(horizon: int = 3) -> TabularMDP:
    P = np.full((2, 2, 2), 0.5)
    P[1, 0] = [0.5, 0.4]
    return TabularMDP(P, np.array([1.0, 0.0]), horizon, np.eye(2), np.array([0.0, 1.0]))
