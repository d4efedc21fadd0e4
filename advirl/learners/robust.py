"""Robust MaxEnt IRL: maximum entropy with generalised regularisation (Dudík, Phillips &
Schapire, JMLR 2007), on the finite-horizon causal model of :mod:`advirl.learners.maxent`.

The learner maximises

    L_β(ŵ) = ŵᵀμ̂ − log Z(ŵ) − β‖ŵ‖_q,    q the dual norm of p (1/p + 1/q = 1),

which is the Lagrange dual of the maximum causal entropy program whose feature
constraint is relaxed to a ball,

    maximise H(π)  subject to  ‖μ(π) − μ̂‖_p ≤ β,

so the relearned soft policy of ``ŵ`` is the most random policy whose features lie within
``β`` of the data's: the minimax (worst-case log-loss) learner over that ball. Its
optimality conditions, with ``g = μ̂ − μ(ŵ)``, are ``g ∈ β ∂‖ŵ‖_q``:

* ``ŵ = 0`` (the uniform policy) exactly when ``‖μ̂ − μ(0)‖_p ≤ β``;
* otherwise ``‖μ(ŵ) − μ̂‖_p = β``: the fitted policy sits on the ball's boundary.

``β = 0`` is MaxEnt IRL itself, computed by exactly its path. The penalty is not smooth
at ``ŵ = 0`` and, for ``q ∈ {1, ∞}``, along coordinate planes. The test above settles
``ŵ = 0`` first, for every norm; elsewhere each norm gets a method that converges (all
keep ``|ŵ_k| ≤ B``):

* ``p = 2`` (``q = 2``): ``‖ŵ‖_2`` is smooth away from 0. L-BFGS-B starts at 0 along
  ``g(0)``, an ascent direction (its slope is ``‖g(0)‖_2 − β > 0``), and every later
  iterate has a larger objective than ``ŵ = 0``, so none reaches the kink. This path runs
  unpreconditioned: scaled variables would take the first step along ``g(0)/σ²``, whose
  slope ``g·g/σ² − β‖g/σ²‖`` can be negative for a ``β`` just below ``‖g(0)‖_2``, and the
  fit would stop at 0.
* ``p = ∞`` (``q = 1``): split variables ``ŵ = a − b`` with ``0 ≤ a, b ≤ B`` make the
  penalty the linear ``β 1ᵀ(a + b)``, and L-BFGS-B solves the smooth box problem.
* ``p = 1`` (``q = ∞``): ``max_ŵ L_β = max_t h(t)`` with
  ``h(t) = max_{‖ŵ‖_∞ ≤ t} [ŵᵀμ̂ − log Z(ŵ)] − βt``, a concave function of ``t`` whose
  inner problem is MaxEnt IRL in the box ``|ŵ_k| ≤ t``. By the envelope theorem
  ``h'(t) = Σ_k |g_k(ŵ_t)| − β``, the sum over the coordinates at the box (the box's
  multipliers), which decreases in ``t``; its root is found by Brent's method.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.optimize import brentq

from advirl.learners.base import LearnerResult, check_mu_hats
from advirl.learners.maxent import Answer, Box, MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import SoftModel, soft_model

NORMS = (1.0, 2.0, np.inf)


def _norm(value: float | str) -> float:
    p = float(value)
    if p not in NORMS:
        raise ValueError(f"learner.norm: must be one of 1, 2 or inf, got {value!r}")
    return p


class RobustMaxEntIRL(MaxEntIRL):
    """MaxEnt IRL with the generalised regularisation ``β‖ŵ‖_q`` (module docstring).

    Args:
        radius: ``β ≥ 0``, the radius of the feature ball (in the units of ``μ``).
        norm: ``p``, the ball's norm: 1, 2 or ``inf`` (the penalty uses its dual).
        **options: the settings of :class:`~advirl.learners.maxent.MaxEntIRL` (L-BFGS only;
            ``l2`` must stay 0: the ball is the regulariser).
    """

    name = "robust_maxent"

    def __init__(self, radius: float = 1.0, norm: float | str = 2.0, **options: Any):
        if options.get("optimizer", "lbfgs") != "lbfgs":
            raise ValueError("learner.optimizer: robust_maxent runs L-BFGS-B only; use learner.optimizer=lbfgs")
        if options.get("l2", 0.0) != 0:
            raise ValueError("learner.l2: robust_maxent's regulariser is learner.radius; set learner.l2=0")
        super().__init__(**options)
        if not radius >= 0:
            raise ValueError(f"learner.radius: must be >= 0, got {radius}")
        self.radius, self.norm = float(radius), _norm(norm)

    @property
    def matches_features(self) -> bool:
        return self.radius == 0

    @property
    def _split(self) -> bool:
        return self.radius > 0 and self.norm == np.inf

    def fit_many(self, mdp: TabularMDP, mu_hats: np.ndarray) -> list[LearnerResult]:
        """:meth:`MaxEntIRL.fit_many`, after the test of ``ŵ = 0``: a row within ``β`` of the
        uniform policy's features gets ``ŵ = 0`` at once, the others their norm's method."""
        if self.radius == 0:
            return super().fit_many(mdp, mu_hats)
        mdp = mdp.without_reward()
        mu_hats = check_mu_hats(mdp, mu_hats)
        start = time.perf_counter()
        uniform = soft_model(mdp, np.zeros(mdp.n_features))
        inside = np.linalg.norm(mu_hats - uniform.features, ord=self.norm, axis=1) <= self.radius
        at_zero = (time.perf_counter() - start) / len(mu_hats) if len(mu_hats) else 0.0
        rows = np.flatnonzero(~inside)
        fits = (
            [self._fit_linf_penalty(mdp, mu_hat, uniform) for mu_hat in mu_hats[rows]]
            if self.norm == 1
            else super().fit_many(mdp, mu_hats[rows])
        )
        found = dict(zip(rows.tolist(), fits, strict=True))
        return [found.get(k) or self._uniform(mdp, mu_hat, uniform, at_zero) for k, mu_hat in enumerate(mu_hats)]

    def _uniform(self, mdp: TabularMDP, mu_hat: np.ndarray, uniform: SoftModel, seconds: float) -> LearnerResult:
        """The fit ``ŵ = 0`` for data within the ball around the uniform policy's features."""
        w = np.zeros(mdp.n_features)
        return LearnerResult(
            weights=w,
            reward=mdp.features @ w,
            policy=uniform.policy,
            iterations=0,
            gap=float(np.abs(mu_hat - uniform.features).max()),
            converged=True,
            trace=[-float(uniform.log_partition)],
            seconds=seconds,
        )

    # p = 2 and p = ∞: MaxEnt's L-BFGS-B path with the penalty in the objective.

    def _lift(self, u: np.ndarray) -> np.ndarray:
        if not self._split:
            return u
        half = len(u) // 2
        return u[:half] - u[half:]

    def _box(self, mu_hat: np.ndarray, nonnegative: np.ndarray) -> Box:
        if self.radius == 0:
            return super()._box(mu_hat, nonnegative)
        # The penalty keeps an absent feature's optimum finite, so every fit starts at ŵ = 0;
        # p = 2 unscaled (module docstring).
        n = len(mu_hat)
        if self._split:
            scale = np.sqrt(np.abs(mu_hat) + 1.0) if self.precondition else np.ones(n)
            return np.zeros(2 * n), np.zeros(2 * n), np.full(2 * n, self.weight_bound), np.tile(scale, 2)
        return np.zeros(n), np.full(n, -self.weight_bound), np.full(n, self.weight_bound), np.ones(n)

    def _objective(self, mu_hat: np.ndarray, answer: Answer, u: np.ndarray) -> tuple[float, np.ndarray]:
        if self.radius == 0:
            return super()._objective(mu_hat, answer, u)
        log_partition, features = answer
        w = self._lift(u)
        data_gap = mu_hat - features
        value = w @ mu_hat - log_partition
        if self._split:
            return value - self.radius * u.sum(), np.concatenate([data_gap, -data_gap]) - self.radius
        assert self.norm == 2  # p = 1 takes its own path (fit_many)
        size = np.linalg.norm(w)
        return value - self.radius * size, data_gap - (self.radius / size * w if size > 0 else 0.0)

    def _converged(self, data_gap: np.ndarray, w: np.ndarray) -> bool:
        """``g ∈ β∂‖ŵ‖_q`` to ``tol`` per coordinate (box coordinates need only push outward)."""
        if self.radius == 0:
            return super()._converged(data_gap, w)
        if self.norm == 2:
            size = np.linalg.norm(w)
            if size == 0:
                return bool(np.linalg.norm(data_gap) <= self.radius + self.tol)
            return super()._converged(data_gap - self.radius * w / size, w)
        assert self.norm == np.inf  # p = 1 takes its own path (fit_many)
        u = np.concatenate([np.maximum(w, 0.0), np.maximum(-w, 0.0)])
        grad = np.concatenate([data_gap, -data_gap]) - self.radius
        return self._stationary(grad, u, np.zeros(len(u)), np.full(len(u), self.weight_bound))

    # p = 1: the penalty β‖ŵ‖_∞, by the root of h'(t) (module docstring).

    def _inner(self, bound: float) -> MaxEntIRL:
        """MaxEnt IRL with this learner's settings in the box ``|ŵ_k| ≤ bound``."""
        return MaxEntIRL(
            optimizer="lbfgs",
            tol=self.tol,
            max_iter=self.max_iter,
            weight_bound=bound,
            lbfgs_memory=self.lbfgs_memory,
            precondition=self.precondition,
        )

    def _slope(self, data_gap: np.ndarray, w: np.ndarray, bound: float) -> float:
        """``h'(t) = Σ_k |g_k| − β`` over the coordinates at the box ``|ŵ_k| = t``."""
        at_box = np.abs(w) >= bound - 1e-9
        return float(np.abs(data_gap[at_box]).sum() - self.radius)

    def _fit_linf_penalty(self, mdp: TabularMDP, mu_hat: np.ndarray, uniform: SoftModel) -> LearnerResult:
        fits: dict[float, tuple[LearnerResult, SoftModel]] = {}

        def fitted(t: float) -> tuple[LearnerResult, SoftModel]:
            if t not in fits:
                fit = self._inner(t).fit(mdp, mu_hat)
                fits[t] = fit, soft_model(mdp, fit.weights)
            return fits[t]

        def slope(t: float) -> float:
            if t == 0:  # every coordinate is at the box
                return float(np.abs(mu_hat - uniform.features).sum() - self.radius)
            fit, model = fitted(t)
            return self._slope(mu_hat - model.features, fit.weights, t)

        # fit_many sent only data outside the ball, where h'(0) = ‖μ̂ − μ(0)‖_1 − β > 0.
        if slope(self.weight_bound) >= 0:
            bound = self.weight_bound
        else:
            bound = brentq(slope, 0.0, self.weight_bound, xtol=1e-9, rtol=4 * np.finfo(float).eps)
        fit, model = fitted(bound)
        w = fit.weights
        return LearnerResult(
            weights=w,
            reward=mdp.features @ w,
            policy=model.policy,
            iterations=sum(found.iterations for found, _ in fits.values()),
            gap=float(np.abs(mu_hat - model.features).max()),
            converged=self._linf_converged(mu_hat - model.features, w),
            trace=[value - self.radius * bound for value in fit.trace],  # L_β where ‖ŵ‖_∞ = t
            seconds=sum(found.seconds for found, _ in fits.values()),
            metrics={"norm_bound": bound},
        )

    def _linf_converged(self, data_gap: np.ndarray, w: np.ndarray) -> bool:
        """``g ∈ β∂‖ŵ‖_∞``: ``g_k = 0`` off the maximum, ``sign g_k = sign ŵ_k`` on it and
        ``Σ|g_k| = β`` there; at ``ŵ = 0``: ``‖g‖_1 ≤ β``; each to ``tol`` a coordinate."""
        size = np.abs(w).max()
        if size == 0:
            return bool(np.abs(data_gap).sum() <= self.radius + self.tol)
        top = np.abs(w) >= size - 1e-9
        inside = np.abs(data_gap[~top]).max(initial=0.0) <= self.tol
        signs = np.all(data_gap[top] * np.sign(w[top]) >= -self.tol)
        at_box_only = size >= self.weight_bound - 1e-9 and self._slope(data_gap, w, size) >= -self.tol
        balanced = abs(self._slope(data_gap, w, size)) <= self.tol * top.sum()
        return bool(inside and signs and (balanced or at_box_only))
