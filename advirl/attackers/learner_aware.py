"""The learner-aware attack: poison the policy the victim deploys, through its MaxEnt fit.

Same threat model and budget as the QCLP (:mod:`advirl.attackers.qclp`), and it also knows
``δ``, the learner and how the learned reward is deployed (a :class:`~advirl.attackers.result.Victim`).
Writing ``μ_A = Φᵀz`` for the features of its occupancy ``z`` and
``μ_mix = (1 − δ) μ̂_E + δ μ_A`` for the expected mixture, it solves

    minimise_{z ∈ Z, ‖μ_A − μ̂_E‖_p ≤ ε}   F(z) = J( deploy( ŵ(μ_mix) ) ),

where ``ŵ(μ)`` is the learner's fit (``μ(ŵ) = μ`` for MaxEnt IRL), ``deploy`` the
evaluator's rule and ``J`` the true return. The attack set is the thesis's, convex.

**Why it differs from the QCLP.** Soft deployment at α = 1 is the MaxEnt policy itself,
so by Theorem 1 ``F = w*ᵀμ_mix``: linear in ``μ_A``, minimised by the QCLP. Greedy
deployment is value iteration on ``r̂ = φŵ``, piecewise constant in ``ŵ``.

**Method: Frank–Wolfe on a smoothed objective, scored exactly.**

1. Start at the QCLP's answer (``g = w*``, the thesis's attack). For greedy deployment,
   first explore chords from it towards the attack set's extreme points in
   :attr:`~LearnerAwareAttacker.starts` random directions (a linear step each, step 4),
   and start the steps from the best point scored (step 5): the exact objective is
   piecewise constant, and its lowest plateaus can be small (on 3-state worlds, a few
   percent of the attack set) and far from where the gradient points.
2. Smooth greedy deployment by soft value iteration at a temperature ``β``, annealed
   over :attr:`LearnerAwareAttacker.temperatures` (the soft target uses ``β = 1``, its own rule).
3. The gradient through the learner: implicit differentiation of ``μ(ŵ) + λŵ = μ_mix``
   gives ``dŵ = (H + λI)⁺ dμ_mix`` on the coordinates off the learner's weight box, with
   ``H = ∂μ/∂ŵ`` by forward mode (:func:`advirl.sensitivity.feature_jacobian`); the
   pseudo-inverse works on the span the learner can move (one-hot features leave
   ``Σ_s μ_s`` fixed, and ``H1 = 0``). With ``∇_ŵ J_β = φᵀ ∇_r̂ J_β``
   (:func:`advirl.sensitivity.return_gradient`),

       ∇_{μ_A} F_β = δ (H + λI)⁺ φᵀ ∇_r̂ J_β.

4. The linear step ``min gᵀμ_A`` over the attack set is the QCLP's program with the
   state reward ``φg`` in place of the true one (a compiled conic program, or the
   certified support solver on large worlds: :mod:`advirl.attackers.support`). A step
   whose solve fails ends its temperature (``attack_failed_steps`` counts them).
5. A line search along ``z + γ(s − z)``, ``γ = 1, ½, ¼, …``, fits the learner at every
   candidate (one batch), moves to the best smoothed value, and scores every candidate
   with the exact deployment; the best exact score seen is the answer.

So its exact ``F`` is never above the QCLP's at the expected mixture (the QCLP's answer
is its first candidate, and the answer is scored once more as the returned policy). It
is a local method, with no certificate of optimality; on tiny worlds, with 16 starts, it
reached a brute-force search's minimum in every case tested (``tests/test_learner_aware.py``). Its
metrics: ``attack_expected_deployed`` (its ``F``), ``attack_expected_deployed_qclp``
(the QCLP's), ``attack_steps``, ``attack_fits`` and ``attack_failed_steps``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from advirl.attackers.base import OccupancyAttacker, polytope
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy
from advirl.attackers.qclp import QCLPAttacker
from advirl.attackers.result import AttackResult, Victim, feature_distance, make_result
from advirl.attackers.support import AUTO_MIN_VARS, FEASIBILITY_RTOL, solve_on_support
from advirl.errors import ConfigError, SolverError
from advirl.evaluation import DEPLOYMENTS, deploy
from advirl.learners.base import LearnerResult
from advirl.learners.maxent import MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import features_of_visits, occupancy, policy_return, soft_value_iteration
from advirl.sensitivity import feature_jacobian, return_gradient

if TYPE_CHECKING:
    import cvxpy as cp

#: A weight this close to the learner's box bound counts as held there (no derivative).
AT_BOUND = 1e-6
#: Singular values of ``H + λI`` below this share of the largest are treated as zero.
RCOND = 1e-10


class LearnerAwareAttacker(OccupancyAttacker):
    """Minimise the true return of the policy deployed on the victim's MaxEnt fit (module docstring).

    Args:
        temperatures: the smoothing temperatures ``β`` of greedy deployment, in the order
            they are used (annealed towards 0).
        steps: Frank–Wolfe steps at each temperature, at most.
        line_search: step sizes ``γ = 2^{-k}``, ``k < line_search``, tried at each step.
        starts: chords explored before the first step (greedy deployment): from the QCLP's
            answer towards the attack set's extreme points in this many random directions
            (from a child of the adversary's stream); the steps start from the best point found.
        gap_tol: stop at a temperature once the Frank–Wolfe gap ``gᵀ(μ_A − s)`` is below
            ``gap_tol · max(1, |J|)``.
        norm, solver, solver_options: the budget's norm and the conic solver, as the QCLP's.
        method: how the QCLP start is solved (:class:`~advirl.attackers.qclp.QCLPAttacker`).
    """

    name = "learner_aware"
    depends_on_delta: ClassVar[bool] = True

    def __init__(
        self,
        temperatures: Sequence[float] = (0.5, 0.2, 0.1, 0.05, 0.02),
        steps: int = 4,
        line_search: int = 5,
        starts: int = 6,
        gap_tol: float = 1e-6,
        norm: float | str = 2,
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
        method: str = "auto",
    ):
        temperatures = tuple(float(beta) for beta in temperatures)
        if not temperatures or not all(beta > 0 and np.isfinite(beta) for beta in temperatures):
            raise ConfigError(f"attacker.temperatures: must be a non-empty list of numbers > 0, got {temperatures}")
        for key, value, least in (("steps", steps, 1), ("line_search", line_search, 1), ("starts", starts, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ConfigError(f"attacker.{key}: must be an integer >= {least}, got {value!r}")
        if not gap_tol >= 0:
            raise ConfigError(f"attacker.gap_tol: must be >= 0, got {gap_tol}")
        super().__init__(norm=norm, solver=solver, solver_options=solver_options)
        self.temperatures, self.steps, self.line_search, self.gap_tol = temperatures, steps, line_search, gap_tol
        self.starts = starts
        self.method = method
        self._start = QCLPAttacker(norm=norm, solver=solver, solver_options=solver_options, method=method)

    def _objective(self, poly: FlowPolytope, x: cp.Variable):
        import cvxpy as cp

        cost = cp.Parameter(poly.n_vars, name="cost")
        return cp.Minimize(cost @ x), {"cost": cost}

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        # Attacker.attack hands an attacker that depends on δ to _aimed; this is the abstract slot.
        raise ValueError("the learner-aware attacker needs the victim it aims at: call attack(..., victim=...)")

    def _aimed(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        victim: Victim,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        learner = victim.learner
        if type(learner) is not MaxEntIRL:
            raise ConfigError(
                f"attacker=learner_aware differentiates through MaxEnt IRL; learner {learner.name!r} "
                f"({type(learner).__name__}) is not it: use learner=maxent, or attacker=qclp"
            )
        if victim.deploy not in DEPLOYMENTS:
            raise ValueError(f"victim.deploy: must be one of {DEPLOYMENTS}, got {victim.deploy!r}")
        if not 0 <= victim.delta <= 1:
            raise ValueError(f"victim.delta: must lie in [0, 1], got {victim.delta}")
        began = time.perf_counter()
        start = self._start.attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)
        first = occupancy(mdp, start.policy)[1]  # exact flow: convex combinations stay on the polytope
        search = _Search(self, mdp, mu_expert, epsilon, victim, learner, first)
        steps = 0
        if victim.delta > 0 and victim.deploy == "greedy":
            # A child stream: the adversary's own stream then samples its demonstrations
            # exactly as it does the QCLP's (common random numbers across attackers).
            search.explore(rng.spawn(1)[0].standard_normal((self.starts, mdp.n_features)))
        x, fit = search.best_x, search.best_fit
        temperatures = (1.0,) if victim.deploy == "soft" else self.temperatures
        for beta in temperatures if victim.delta > 0 else ():
            for _ in range(self.steps):
                moved = search.step(x, fit, beta)
                if moved is None:
                    break
                (x, fit), steps = moved, steps + 1
        policy, score = search.answer(start.policy)
        result = make_result(
            attacker=self.name,
            mdp=mdp,
            policy=policy,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status="searched",
            objective=score,
            solve_time=time.perf_counter() - began,
        )
        diagnostics = {
            "attack_expected_deployed": score,
            "attack_expected_deployed_qclp": search.start_score,
            "attack_steps": float(steps),
            "attack_fits": float(search.fits),
            "attack_failed_steps": float(search.failed),
        }
        return replace(result, diagnostics=diagnostics)

    def linear_step(
        self, mdp: TabularMDP, reward: np.ndarray, mu_expert: np.ndarray, epsilon: float
    ) -> np.ndarray | None:
        """The exact occupancy ``(T, S, A)`` of a minimiser of the return of the state reward
        ``reward`` over the attack set: the QCLP's program with another reward, on a
        certified support where the QCLP would use one (else one compiled conic program).
        ``None`` where the solver does not end optimal: a step of the search, not the answer."""
        poly = polytope(mdp)
        if self.norm == 2.0 and self.method in ("auto", "support") and poly.n_vars >= AUTO_MIN_VARS:
            # The whole program with a parametrised cost of ~35k entries takes cvxpy close to a
            # minute to compile (Four Rooms): a support that finds no certificate ends the step.
            found = solve_on_support(mdp, poly, mu_expert, epsilon, self.solver, self.solver_options, reward)
            return None if found is None else found.occupancy
        program = self._program(mdp)
        program.mu_expert.value = mu_expert
        program.epsilon.value = epsilon
        program.extra["cost"].value = mdp.discounts[poly.t] * reward[poly.s]
        try:
            status, _ = self._solve(program.problem)
        except SolverError:
            return None
        if status != "optimal" or program.x.value is None:
            return None
        x = occupancy(mdp, policy_from_occupancy(poly.to_full(program.x.value)))[1]
        inside = feature_distance(features_of(mdp, x), mu_expert, self.norm) <= epsilon * (1 + FEASIBILITY_RTOL)
        return x if inside else None


def features_of(mdp: TabularMDP, x: np.ndarray) -> np.ndarray:
    """``μ = Σ_t γ^t Σ_{s,a} x_t(s,a) φ(s)`` of an occupancy ``(T, S, A)``."""
    return features_of_visits(mdp, x.sum(axis=2)[..., None])[:, 0]


def smoothed_gradient(mdp: TabularMDP, learner: MaxEntIRL, fit: LearnerResult, beta: float) -> tuple[float, np.ndarray]:
    """``(J_β, ∇_μ J_β)``: the true return of the policy deployed soft at ``β`` on the
    MaxEnt ``fit`` to a feature expectation ``μ``, and its gradient with respect to ``μ``
    through the fit (module docstring, step 3): ``(H + λI)⁺ φᵀ ∇_r̂ J_β`` on the weights
    off the learner's box, 0 on those held at it."""
    w = fit.weights
    value, grad_reward = return_gradient(mdp, fit.reward, beta)
    grad_w = mdp.features.T @ grad_reward
    bound = learner.weight_bound
    free = np.flatnonzero((w > -bound + AT_BOUND) & (w < bound - AT_BOUND))
    hessian = feature_jacobian(mdp, w, free)[free] + learner.l2 * np.eye(len(free))
    grad_mu = np.zeros(mdp.n_features)
    grad_mu[free] = np.linalg.lstsq(hessian, grad_w[free], rcond=RCOND)[0]
    return value, grad_mu


def expected_deployed_return(mdp: TabularMDP, mu_expert: np.ndarray, policy: np.ndarray, victim: Victim) -> float:
    """``F``: the true return of the policy deployed on the victim's fit to the expected
    mixture ``(1 − δ) μ̂_E + δ μ(policy)`` (any learner that fits a feature expectation)."""
    mu_mix = (1 - victim.delta) * np.asarray(mu_expert, dtype=float) + victim.delta * features_of(
        mdp, occupancy(mdp, policy)[1]
    )
    return policy_return(mdp, deploy(mdp, victim.learner.fit(mdp, mu_mix).reward, victim.deploy))


class _Search:
    """One attack's search: the victim, the current fit, and the best candidate scored."""

    def __init__(
        self,
        attacker: LearnerAwareAttacker,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        victim: Victim,
        learner: MaxEntIRL,
        start: np.ndarray,
    ):
        self.attacker, self.mdp, self.mu_expert, self.epsilon, self.victim = attacker, mdp, mu_expert, epsilon, victim
        self.learner = learner  # the victim's
        self.fits, self.failed = 0, 0  # learner fits, linear steps that failed
        self.best_score, self.best_x = np.inf, start
        self.best_fit = self.chords(start, start[None], 1)[1][0]
        self.start_score = self.best_score  # the QCLP's F

    def chords(self, x: np.ndarray, vertices: np.ndarray, points: int) -> tuple[np.ndarray, list[LearnerResult]]:
        """Score ``x + γ(v − x)`` for each of ``vertices`` and ``γ = 1, ½, …, 2^{1−points}``:
        the victim's learner is fitted at each candidate's expected mixture (one batch) and
        its deployment scored exactly, the best kept. Returns the candidates and their fits."""
        mdp, delta = self.mdp, self.victim.delta
        gammas = 0.5 ** np.arange(points)
        candidates = (x[None, None] + gammas[None, :, None, None, None] * (vertices - x[None])[:, None]).reshape(
            -1, *x.shape
        )
        mus = np.stack([features_of(mdp, c) for c in candidates])
        fits = self.learner.fit_many(mdp, (1 - delta) * self.mu_expert[None] + delta * mus)
        self.fits += len(fits)
        exact = [policy_return(mdp, deploy(mdp, f.reward, self.victim.deploy)) for f in fits]
        best = int(np.argmin(exact))  # the first of equal scores: the longest step
        if exact[best] < self.best_score:
            self.best_score, self.best_x, self.best_fit = float(exact[best]), candidates[best], fits[best]
        return candidates, fits

    def explore(self, directions: np.ndarray) -> None:
        """Chords from the current best towards the attack set's extreme points in
        ``directions`` (rows of feature weights), for the steps to start from the best found."""
        ends = [self._linear_step(g) for g in directions]
        found = [end for end in ends if end is not None]
        if found:
            self.chords(self.best_x, np.stack(found), self.attacker.line_search)

    def _linear_step(self, direction: np.ndarray) -> np.ndarray | None:
        """The attack set's extreme point that minimises ``directionᵀμ_A`` (scale-free: the
        direction is normalised for the solver's sake), counting the steps that fail."""
        scale = np.abs(direction).max()
        found = None
        if scale > 0:
            found = self.attacker.linear_step(
                self.mdp, self.mdp.features @ (direction / scale), self.mu_expert, self.epsilon
            )
            self.failed += found is None
        return found

    def step(self, x: np.ndarray, fit: LearnerResult, beta: float) -> tuple[np.ndarray, LearnerResult] | None:
        """One Frank–Wolfe step from the occupancy ``x`` (the learner's ``fit`` at its
        mixture) at temperature ``β``: the new occupancy and its fit, or ``None`` where
        the gap closed or no step size lowered ``J_β``."""
        mdp, delta = self.mdp, self.victim.delta
        value, grad_mu = smoothed_gradient(mdp, self.learner, fit, beta)
        vertex = self._linear_step(grad_mu)
        if vertex is None:
            return None
        gap = delta * grad_mu @ (features_of(mdp, x) - features_of(mdp, vertex))
        if gap <= self.attacker.gap_tol * max(1.0, abs(value)):
            return None
        candidates, fits = self.chords(x, vertex[None], self.attacker.line_search)
        smooth = [policy_return(mdp, soft_value_iteration(mdp, f.reward, beta).policy) for f in fits]
        k = int(np.argmin(smooth))
        return (candidates[k], fits[k]) if smooth[k] < value else None

    def answer(self, start: np.ndarray) -> tuple[np.ndarray, float]:
        """The policy of the best candidate and its ``F``, scored once more as the pipeline
        would score that policy (its own occupancy's features can differ from the
        candidate's in the last bits, and the fit's path with them); the QCLP's ``start``
        policy and score where that is not below the start's."""
        if self.best_score >= self.start_score:
            return start, self.start_score
        policy = policy_from_occupancy(self.best_x)
        score = expected_deployed_return(self.mdp, self.mu_expert, policy, self.victim)
        self.fits += 1
        return (policy, score) if score < self.start_score else (start, self.start_score)
