"""Trajectory filters: drop the demonstrations that look adversarial, learn from the rest.

* :func:`spectral_filter` (after Diakonikolas et al. 2016, 2017) — outliers that move the
  mean must inflate the variance along the direction they move it. Repeat: take the top
  eigenpair ``(λ, v)`` of the covariance of the kept counts and the projections
  ``p_n = vᵀ(x_n − x̄)``; stop when ``λ ≤ threshold·σ̂²``, else drop the ``⌈step·N⌉`` kept
  points with the largest ``|p_n − median(p)|``, and never drop more than ``max_removed·N``.
  **Threshold rule.** The papers compare ``λ`` with a known bound on the clean covariance;
  the defender here knows none, so ``σ̂`` is a robust scale of the same projections,
  ``1.4826·MAD(p)`` (the standard deviation for Gaussian data, unmoved by a minority of
  outliers), or ``1.2533·mean|p − median(p)|`` when more than half the projections
  coincide. Clean Gaussian data give ``λ/σ̂² ≈ 1``; a planted cluster far along ``v``
  gives a large ratio until it is gone.
* :class:`LikelihoodFilter` — fit the learner (MaxEnt IRL by default) to all the data,
  score each trajectory by its log-likelihood ``Σ_t log π̂_t(a_t|s_t)`` under the relearned
  policy (probabilities floored at ``PROB_FLOOR``), and drop the
  fraction ``f`` whose score is furthest from the median on *either* side: too unlikely, or
  too regular (the value-minimising adversary's near-deterministic trajectories can be
  more likely than the expert's). Then refit on the rest; with ``rounds > 1``, rescore all
  the data under the refit policy and filter again.
"""

from __future__ import annotations

import numpy as np

from advirl.data import Trajectories, feature_counts, log_likelihoods
from advirl.defences.base import Defence, fitted
from advirl.defences.robust_mean import check_count, check_fraction
from advirl.learners import Learner
from advirl.mdp import TabularMDP

#: Consistency factors: σ = 1.4826·MAD and σ = 1.2533·(mean absolute deviation) for Gaussian data.
MAD_TO_SIGMA = 1.4826
MEAN_ABS_TO_SIGMA = 1.2533


def robust_scale(p: np.ndarray) -> float:
    """A Gaussian-consistent robust standard deviation of ``p`` (module docstring)."""
    deviation = np.abs(p - np.median(p))
    mad = float(np.median(deviation))
    return MAD_TO_SIGMA * mad if mad > 0 else MEAN_ABS_TO_SIGMA * float(deviation.mean())


def spectral_filter(x: np.ndarray, threshold: float, step: float, max_removed: float) -> np.ndarray:
    """Which rows of ``x`` ``(N, d)`` the filter keeps (module docstring), as a boolean mask."""
    n = x.shape[0]
    kept = np.ones(n, dtype=bool)
    per_round = max(1, int(np.ceil(step * n)))
    budget = int(np.floor(max_removed * n))
    while n - kept.sum() < budget and kept.sum() > 1:
        rows = x[kept]
        centred = rows - rows.mean(axis=0)
        eigenvalues, eigenvectors = np.linalg.eigh(centred.T @ centred / len(rows))
        projection = centred @ eigenvectors[:, -1]
        scale = robust_scale(projection)
        if scale == 0 or eigenvalues[-1] <= threshold * scale**2:  # scale 0: all projections equal
            break
        drop = min(per_round, budget - (n - kept.sum()))
        extreme = np.argsort(-np.abs(projection - np.median(projection)), kind="stable")[:drop]
        kept[np.flatnonzero(kept)[extreme]] = False
    return kept


class SpectralFilter(Defence):
    """Spectral filtering of the feature counts, then the mean of what is kept.

    Args:
        threshold: stop when the top eigenvalue is at most this many robust variances.
        step: the fraction of ``N`` dropped per round.
        max_removed: at most this fraction of ``N`` is dropped, in ``[0, 1)``.
    """

    name = "spectral_filter"

    def __init__(self, threshold: float = 2.0, step: float = 0.01, max_removed: float = 0.5):
        if not threshold >= 1:
            raise ValueError(f"defence.threshold: must be >= 1 (a clean sample has ratio ~1), got {threshold}")
        if not 0 < step <= 1:
            raise ValueError(f"defence.step: must lie in (0, 1], got {step}")
        self.threshold, self.step = float(threshold), float(step)
        self.max_removed = check_fraction("max_removed", max_removed, 1.0)

    def learner_input(self, mdp, demos, rng):
        counts = feature_counts(mdp, demos)
        kept = spectral_filter(counts, self.threshold, self.step, self.max_removed)
        return counts[kept].mean(axis=0), kept


def least_extreme(scores: np.ndarray, fraction: float) -> np.ndarray:
    """Mask keeping all but the ``⌊fraction·N + ½⌋`` scores furthest from their median."""
    n = len(scores)
    drop = int(np.floor(fraction * n + 0.5))
    kept = np.ones(n, dtype=bool)
    kept[np.argsort(-np.abs(scores - np.median(scores)), kind="stable")[:drop]] = False
    return kept


class LikelihoodFilter(Defence):
    """Two-sided likelihood filtering under the relearned policy (module docstring).

    Args:
        fraction: ``f ∈ [0, 1)``, the share of trajectories dropped.
        rounds: learn–filter–relearn rounds, ``≥ 1``.
    """

    name = "likelihood_filter"

    def __init__(self, fraction: float = 0.2, rounds: int = 1):
        self.fraction = check_fraction("fraction", fraction, 1.0)
        self.rounds = check_count("rounds", rounds)

    def defend(self, mdp: TabularMDP, demos: Trajectories, learner: Learner, rng: np.random.Generator):
        counts = feature_counts(mdp, demos)
        result = fitted(mdp, counts.mean(axis=0), learner, demos=demos)
        for _ in range(self.rounds):
            if result.learned.policy is None:
                learner.refuse("has no relearned policy, so defence=likelihood_filter cannot score trajectories")
            kept = least_extreme(log_likelihoods(demos, result.learned.policy), self.fraction)
            result = fitted(mdp, counts[kept].mean(axis=0), learner, kept, demos)
        return result
