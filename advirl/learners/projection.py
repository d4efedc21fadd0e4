"""Apprenticeship learning by projection (Abbeel & Ng, ICML 2004), finite horizon.

The method looks for a policy whose feature expectation is within ``t`` of the data's
``μ̂``; any reward ``w`` with ``‖w‖_2 ≤ 1`` then gives it a return within ``t`` of the
data's under ``w``. Start from a policy ``π_0`` (greedy on ``ŵ = 0``: the lowest action
everywhere) and ``μ̄_0 = μ(π_0)``; then for ``i = 1, 2, …``:

    w_i = μ̂ − μ̄_{i−1},   stop if t_i = ‖w_i‖_2 ≤ t,
    π_i = greedy policy of r̂ = φ w_i (value iteration),   μ_i = μ(π_i),
    μ̄_i = μ̄_{i−1} + α_i (μ_i − μ̄_{i−1}),   α_i = clip((μ_i − μ̄_{i−1})ᵀ w_i / ‖μ_i − μ̄_{i−1}‖², 0, 1),

the projection of ``μ̂`` onto the segment ``[μ̄_{i−1}, μ_i]``. ``μ̄_i`` is the feature
expectation of a mixture of ``π_0 … π_i`` with weights tracked along the way.

Guarantee. When ``μ̂`` is achievable, ``π_i`` maximises ``w_iᵀμ``, so
``(μ_i − μ̄_{i−1})ᵀ w_i ≥ (μ̂ − μ̄_{i−1})ᵀ w_i = t_i²`` and the projection gives
``t_{i+1}² ≤ t_i² − t_i⁴/D²`` with ``D`` the diameter of the achievable set, hence
``t_i² ≤ D²/i``: at most ``⌈D²/t²⌉`` iterations to reach ``t`` (the explicit form of the
paper's Theorem 1 for this method; its ``O(k/((1−γ)²t²) log(k/((1−γ)t)))`` bound covers
it). Sampled data need not be achievable (CliffWorld's wind): the distance then falls towards
the distance from ``μ̂`` to the achievable set, and the fit ends unconverged, at
``max_iter`` or where a step no longer moves ``μ̄`` (``α_i = 0``: then ``μ̄`` is that
nearest achievable point).

What it hands back. The deployed policy is the mixture: one Markov policy with the
mixture's state–action occupancy at every step, ``π_t(a|s) = Σ_i λ_i x^i_t(s,a) / Σ_i λ_i
D^i_t(s)``, which has the mixture's feature expectation and expected return (the paper
draws one ``π_i`` per episode: the same expectation, another spread). It is also the
relearned policy (``return_relearned``), the only policy the method fits to the data.
``ŵ`` is the last ``w_i`` and ``also["last_greedy"]`` its greedy policy.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from advirl.learners.base import Learner, LearnerResult, check_mu_hats
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, occupancy, value_iteration

if TYPE_CHECKING:
    from advirl.data import Trajectories


def occupancy_policy(x: np.ndarray) -> np.ndarray:
    """The Markov policy ``(T, S, A)`` of a state–action occupancy ``x`` ``(T, S, A)``:
    ``x_t(s,a) / Σ_a x_t(s,a)``, uniform where ``x`` never is (eq. 4.6)."""
    visits = x.sum(axis=2, keepdims=True)
    return np.where(visits > 0, x / np.where(visits > 0, visits, 1.0), 1.0 / x.shape[2])


class ProjectionIRL(Learner):
    """Abbeel & Ng's projection method (module docstring).

    Args:
        tol: ``t``, the target feature distance ``‖μ̄ − μ̂‖_2``.
        max_iter: iteration cap.
    """

    name = "projection"

    @property
    def matches_features(self) -> bool:
        return True  # to within t: the prediction errs by at most ‖w*‖₂·t

    def __init__(self, tol: float = 0.1, max_iter: int = 500):
        if not tol > 0:
            raise ValueError(f"learner.tol: must be > 0, got {tol}")
        if not max_iter >= 1:
            raise ValueError(f"learner.max_iter: must be >= 1, got {max_iter}")
        self.tol, self.max_iter = float(tol), int(max_iter)

    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        start = time.perf_counter()
        mdp = mdp.without_reward()
        mu_hat = check_mu_hats(mdp, np.asarray(mu_hat, dtype=float)[None])[0]
        w = np.zeros(mdp.n_features)
        last = value_iteration(mdp, mdp.features @ w).policy
        mean, mixed = feature_expectation(mdp, last), occupancy(mdp, last)[1]  # μ̄ and its occupancy x̄
        weights = np.ones(1)
        trace = [float(np.linalg.norm(mu_hat - mean))]
        while trace[-1] > self.tol and len(trace) <= self.max_iter:
            w = mu_hat - mean
            last = value_iteration(mdp, mdp.features @ w).policy
            step = feature_expectation(mdp, last) - mean
            alpha = float(np.clip(step @ w / (step @ step), 0.0, 1.0)) if step @ step > 0 else 0.0
            if alpha == 0:
                # The policy best for w_i gets no closer: μ̄ is already the achievable point
                # nearest μ̂ (the projection's optimality condition), and no step would move.
                break
            weights = np.append((1 - alpha) * weights, alpha)
            mean, mixed = mean + alpha * step, (1 - alpha) * mixed + alpha * occupancy(mdp, last)[1]
            trace.append(float(np.linalg.norm(mu_hat - mean)))
        mixture = occupancy_policy(mixed)
        return LearnerResult(
            weights=w,
            reward=mdp.features @ w,
            policy=mixture,
            iterations=len(trace) - 1,
            gap=float(np.abs(mu_hat - feature_expectation(mdp, mixture)).max()),
            converged=trace[-1] <= self.tol,
            trace=trace,
            seconds=time.perf_counter() - start,
            deployed=mixture,
            also={"last_greedy": last},
            metrics={"distance": trace[-1], "policies": float(np.count_nonzero(weights))},
        )
