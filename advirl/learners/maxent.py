"""Finite-horizon maximum causal entropy IRL (thesis Algorithm 1), linear reward ``r̂ = φŵ``.

The learner maximises the log-likelihood of the demonstrations under the soft-optimal
policy of ``r̂`` at temperature 1,

    L(ŵ) = ŵᵀμ̂ − log Z(ŵ) − (λ/2)‖ŵ‖²,    log Z(ŵ) = Σ_s p0(s) V_0(s),

with ``V`` from soft value iteration on ``r̂``. ``L`` is concave and

    ∇L(ŵ) = μ̂ − μ(ŵ) − λŵ,

where ``μ(ŵ)`` is the feature expectation of the soft policy. At the optimum (λ = 0)
the relearned policy matches the demonstrations' features exactly.

Well-posedness: with one-hot features, a state the demonstrations never visit has its
optimum at ``ŵ(s) = −∞``. The weights are therefore kept in a box ``|ŵ_k| ≤ B``
(``weight_bound``): at ``B = 50`` the soft policy's visits to such a state are below
``e^{-50}``-scale, far inside ``tol``. Non-finite weights or policies raise
:class:`~advirl.errors.LearnerDivergedError`.

Preconditioned start (``precondition=True``, L-BFGS only). Neither part moves the
optimum, only the path to it:

* A feature that is nonnegative in every state and absent from the demonstrations
  (``μ̂_k = 0``) has, for ``λ = 0``, ``∂L/∂ŵ_k = −μ_k(ŵ) ≤ 0`` everywhere, so ``ŵ_k = −B`` is optimal
  whatever the other weights: the fit starts there (on Four Rooms, ~100 of 260 states).
* L-BFGS runs on ``v = σ ⊙ ŵ`` with ``σ_k = sqrt(|μ̂_k| + 1)``. For indicator features
  the Hessian's diagonal is the variance of a visit count, about its mean ``μ̂_k`` near
  the optimum, so this equalises the curvature L-BFGS starts from.

With a memory of 80, Four Rooms fits take a third of the evaluations of the plain start
``ŵ = 0`` with a memory of 20 (``precondition=False``), and end as close to the optimum
(``scripts/bench.py``, learner rows).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Generator
from typing import TYPE_CHECKING

import numpy as np

from advirl.adapters.lbfgsb import lbfgsb_steps
from advirl.errors import LearnerDivergedError
from advirl.learners.base import Learner, LearnerResult, check_mu_hats
from advirl.learners.lockstep import lockstep
from advirl.mdp import TabularMDP
from advirl.planning import SoftModel, check_policy, soft_models, soft_partitions

if TYPE_CHECKING:
    from advirl.data import Trajectories

OPTIMIZERS = ("lbfgs", "gradient")
#: Weights beyond this magnitude make soft value iteration meaningless in float64.
EXPLODED = 1e8
STEPS = ("adam", "plain")
#: ``(log Z(ŵ), μ(ŵ))``, what the batch a fit runs in answers for a point ``ŵ``.
Answer = tuple[float, np.ndarray]
#: What an optimiser hands back: ``ŵ``, its iteration count and the objective per iteration.
Fit = tuple[np.ndarray, int, list[float]]
#: The optimiser's start ``u``, its bounds ``lower ≤ u ≤ upper`` and its preconditioner ``σ``.
Box = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
#: An optimiser run: yields each ``ŵ`` to evaluate, is sent its :data:`Answer`, returns a :data:`Fit`.
FitSteps = Generator[np.ndarray, Answer, Fit]


class MaxEntIRL(Learner):
    """MaxEnt IRL on feature expectations.

    Args:
        optimizer: ``"lbfgs"`` (scipy L-BFGS-B on the exact objective and gradient)
            or ``"gradient"`` (Algorithm 1: ascent along ``μ̂ − μ(ŵ)``).
        step: for ``"gradient"``: ``"adam"`` or ``"plain"`` steps.
        lr: learning rate of ``"gradient"``.
        l2: ``λ``, the L2 penalty.
        tol: stop when ``‖∇L(ŵ)‖_∞ ≤ tol`` (with ``λ = 0``: ``‖μ̂ − μ(ŵ)‖_∞ ≤ tol``).
        max_iter: iteration cap.
        weight_bound: ``B`` in ``|ŵ_k| ≤ B`` (clipping for ``"gradient"``).
        lbfgs_memory: L-BFGS history length (scipy's ``maxcor``), at most ``d``; with the
            preconditioned start, 80 takes 40% fewer evaluations than 20 on Four Rooms.
        precondition: start L-BFGS from the preconditioned point of the module docstring;
            ``False``: the plain start ``ŵ = 0`` in the original coordinates.
    """

    name = "maxent"
    batches = True

    @property
    def matches_features(self) -> bool:
        return self.l2 == 0

    def __init__(
        self,
        optimizer: str = "lbfgs",
        step: str = "adam",
        lr: float = 0.01,
        l2: float = 0.0,
        tol: float = 1e-3,
        max_iter: int = 1000,
        weight_bound: float = 50.0,
        lbfgs_memory: int = 80,
        precondition: bool = True,
    ):
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer: must be one of {OPTIMIZERS}, got {optimizer!r}")
        if step not in STEPS:
            raise ValueError(f"step: must be one of {STEPS}, got {step!r}")
        for key, value in [
            ("lr", lr),
            ("tol", tol),
            ("max_iter", max_iter),
            ("weight_bound", weight_bound),
            ("lbfgs_memory", lbfgs_memory),
        ]:
            if not value > 0:
                raise ValueError(f"learner.{key}: must be > 0, got {value}")
        if not l2 >= 0:
            raise ValueError(f"learner.l2: must be >= 0, got {l2}")
        self.optimizer, self.step, self.lr, self.l2 = optimizer, step, float(lr), float(l2)
        self.tol, self.max_iter, self.weight_bound = float(tol), int(max_iter), float(weight_bound)
        self.lbfgs_memory = int(lbfgs_memory)
        self.precondition = bool(precondition)

    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        """Learn ``ŵ`` from the demonstrations' feature expectation ``μ̂`` (``demos`` is not read).

        Only the dynamics and features of ``mdp`` are used; its true reward is dropped
        before anything else happens.
        """
        return self.fit_many(mdp, np.asarray(mu_hat, dtype=float)[None])[0]

    def fit_many(self, mdp: TabularMDP, mu_hats: np.ndarray) -> list[LearnerResult]:
        """:meth:`fit` for each row of ``mu_hats`` ``(K, d)``, the ``K`` fits run in lockstep
        with their soft value iterations batched (:mod:`advirl.learners.lockstep`). Each
        result is bit for bit what :meth:`fit` gives alone; ``seconds`` is the batch's wall
        time over ``K``. Raises the first fit's error, if any fails."""
        mdp = mdp.without_reward()
        mu_hats = check_mu_hats(mdp, mu_hats)
        if not len(mu_hats):
            return []
        start = time.perf_counter()
        if self.optimizer == "lbfgs":
            nonnegative = np.all(mdp.features >= 0, axis=0)
            runs = [self._lbfgs(mu_hat, nonnegative) for mu_hat in mu_hats]
        else:
            runs = [self._gradient(mu_hat) for mu_hat in mu_hats]
        found = lockstep(runs, functools.partial(self._models, mdp))
        for outcome in found:
            if isinstance(outcome, Exception):
                raise outcome
        weights = np.stack([w for w, _, _ in found])
        if not np.all(np.isfinite(weights)):
            raise LearnerDivergedError(
                "learner produced non-finite weights; lower `learner.lr` or use `learner.optimizer=lbfgs`"
            )
        models = soft_models(mdp, weights)
        seconds = (time.perf_counter() - start) / len(mu_hats)
        return [
            self._result(mdp, mu_hat, w, models.model(k), iterations, trace, seconds)
            for k, (mu_hat, w, (_, iterations, trace)) in enumerate(zip(mu_hats, weights, found, strict=True))
        ]

    def _result(
        self,
        mdp: TabularMDP,
        mu_hat: np.ndarray,
        weights: np.ndarray,
        model: SoftModel,
        iterations: int,
        trace: list[float],
        seconds: float,
    ) -> LearnerResult:
        try:
            check_policy(mdp, model.policy, "relearned policy")
        except ValueError as err:
            raise LearnerDivergedError(f"learner diverged: {err}; lower `learner.lr`") from err
        return LearnerResult(
            weights=weights,
            reward=mdp.features @ weights,
            policy=model.policy,
            iterations=iterations,
            gap=float(np.abs(mu_hat - model.features).max()),
            converged=bool(self._converged(mu_hat - model.features, weights)),
            trace=trace,
            seconds=seconds,
        )

    @staticmethod
    def _models(mdp: TabularMDP, indices: list[int], weights: np.ndarray) -> list[tuple[float, np.ndarray] | Exception]:
        """``(log Z(ŵ), μ(ŵ))`` for each row of ``weights``, in one batch."""
        finite = np.all(np.abs(weights) < EXPLODED, axis=1)
        answers: list[tuple[float, np.ndarray] | Exception] = [
            LearnerDivergedError(
                f"learner weights exploded (max |w| = {np.abs(w).max():.3g}); lower `learner.lr` "
                "or keep `learner.weight_bound` finite"
            )
            for w in weights
        ]
        rows = np.flatnonzero(finite)
        if len(rows):
            log_partition, features = soft_partitions(mdp, weights[rows])
            for j, row in enumerate(rows):
                answers[row] = (float(log_partition[j]), features[j])
        return answers

    def _objective(self, mu_hat: np.ndarray, answer: Answer, w: np.ndarray) -> tuple[float, np.ndarray]:
        """``L`` and its gradient in the optimiser's variables ``u`` (here ``u = ŵ``) from the
        batch's answer ``(log Z(ŵ), μ(ŵ))`` at ``ŵ = lift(u)``."""
        log_partition, features = answer
        value = w @ mu_hat - log_partition - 0.5 * self.l2 * w @ w
        return value, mu_hat - features - self.l2 * w

    def _lift(self, u: np.ndarray) -> np.ndarray:
        """The weights ``ŵ`` of the optimiser's variables ``u``."""
        return u

    def _box(self, mu_hat: np.ndarray, nonnegative: np.ndarray) -> Box:
        """The optimiser's start, its bounds ``lower ≤ u ≤ upper`` and the preconditioner ``σ``
        (L-BFGS-B runs on ``σ ⊙ u``)."""
        n = len(mu_hat)
        u, scale = np.zeros(n), np.ones(n)
        if self.precondition:
            if self.l2 == 0:  # with λ > 0 the optimum of an absent feature is finite
                u = np.where(nonnegative & (mu_hat == 0), -self.weight_bound, 0.0)
            scale = np.sqrt(np.abs(mu_hat) + 1.0)
        return u, np.full(n, -self.weight_bound), np.full(n, self.weight_bound), scale

    def _converged(self, data_gap: np.ndarray, w: np.ndarray) -> bool:
        """The stopping rule at ``ŵ``, from ``μ̂ − μ(ŵ)``."""
        bound = np.full(len(w), self.weight_bound)
        return self._stationary(data_gap - self.l2 * w, w, -bound, bound)

    def _stationary(self, grad: np.ndarray, u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        """KKT test in the box: a coordinate at its bound only needs the gradient to push outward."""
        at_lower = u <= lower + 1e-9
        at_upper = u >= upper - 1e-9
        projected = np.where(at_lower, np.maximum(grad, 0.0), np.where(at_upper, np.minimum(grad, 0.0), grad))
        return np.abs(projected).max() <= self.tol

    def _lbfgs(self, mu_hat: np.ndarray, nonnegative: np.ndarray) -> FitSteps:
        """L-BFGS-B on ``−L`` in the box, ``ftol = gtol = 0``, from the preconditioned
        start (module docstring) if asked, stopped by the stationarity test at the first
        point that passes it (which may be a line-search trial).

        Where ``setulb`` stops short of the test (``L`` flat to machine precision along
        its direction, seen where weights sit at ``±B``), it restarts from its last point
        with an empty memory, until ``max_iter`` iterations in all or a restart that
        makes no step.
        """
        u, lower, upper, scale = self._box(mu_hat, nonnegative)
        v, n = u * scale, len(u)
        trace: list[float] = []
        evaluations, iterations, last_u, last_value = 0, 0, np.zeros(0), 0.0
        while True:
            left = self.max_iter - iterations
            steps = lbfgsb_steps(v, lower * scale, upper * scale, min(self.lbfgs_memory, n), left, 2 * left)
            request = next(steps)
            try:
                while True:
                    kind, x = request
                    u = x / scale
                    w = self._lift(u)
                    if kind == "iterate":
                        same = np.array_equal(u, last_u)
                        trace.append(float(last_value) if same else float(self._objective(mu_hat, (yield w), u)[0]))
                        request = steps.send(None)
                        continue
                    evaluations += 1
                    value, grad = self._objective(mu_hat, (yield w), u)
                    if not np.isfinite(value):
                        raise LearnerDivergedError("learner objective became non-finite")
                    last_u, last_value = u, value
                    if self._stationary(grad, u, lower, upper):
                        # The start (no step taken), or the trial point of the iteration
                        # after the last completed one, which has no trace entry yet.
                        trace.append(float(value))
                        return w, len(trace) - 1 + (evaluations > 1), trace
                    request = steps.send((-value, -grad / scale))
            except StopIteration as done:
                v, steps_taken, _ = done.value
            iterations += steps_taken
            if steps_taken == 0 or iterations >= self.max_iter:
                return self._lift(v / scale), iterations, trace

    def _gradient(self, mu_hat: np.ndarray) -> FitSteps:
        w = np.zeros(len(mu_hat))
        bound = np.full(len(w), self.weight_bound)
        m = np.zeros_like(w)
        v = np.zeros_like(w)
        beta1, beta2, eps = 0.9, 0.999, 1e-8
        trace: list[float] = []
        for it in range(1, self.max_iter + 1):
            value, grad = self._objective(mu_hat, (yield w), w)
            trace.append(float(value))
            if not np.isfinite(value) or not np.all(np.isfinite(grad)):
                raise LearnerDivergedError(
                    f"learner diverged at iteration {it} (objective {value}); lower `learner.lr`"
                )
            if self._stationary(grad, w, -bound, bound):
                return w, it - 1, trace
            if self.step == "adam":
                m = beta1 * m + (1 - beta1) * grad
                v = beta2 * v + (1 - beta2) * grad**2
                update = self.lr * (m / (1 - beta1**it)) / (np.sqrt(v / (1 - beta2**it)) + eps)
            else:
                update = self.lr * grad
            w = np.clip(w + update, -self.weight_bound, self.weight_bound)
        return w, self.max_iter, trace
