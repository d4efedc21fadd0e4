"""The value-minimising attack of the thesis (eq. 4.4, Algorithm 2), and its adaptive variants.

    minimise_x   Σ_t γ^t Σ_{s,a} x_t(s,a) r(s)  −  τ·H(x)          (true return, entropy bonus)
    subject to   ‖Σ_t γ^t Σ_{s,a} x_t(s,a) φ(s) − μ̂_E‖_p ≤ ε       (stealth)
                 x ≥ 0, Σ_a x_0(s,a) = p0(s),
                 Σ_a x_t(s,a) = Σ_{s',a'} P(s|s',a') x_{t-1}(s',a')  (Bellman flow)

With ``τ = 0`` (the thesis) and ``p = 2`` this is a second-order cone program (a QCLP in
the thesis' words); with ``p ∈ {1, ∞}`` a linear program. The adversary's demonstrations
have features close to the expert's, so MaxEnt IRL, which only matches features, is pulled
towards a reward under which the worst occupancy in the ball looks good.

``τ > 0`` adds the undiscounted causal entropy ``H`` (:mod:`advirl.attackers.dual`): the
adversary gives up some harm for trajectories as varied as the expert's, against defences
that single out regular (near-deterministic) trajectories. Writing ``x_τ`` for its answer,
``x_0`` for the QCLP's and ``x_∞`` for the max-entropy baseline's (``attacker=random``),
optimality against each gives the two-sided bounds

    return(x_0) ≤ return(x_τ) ≤ return(x_0) + τ·T·log A,
    H(x_∞) − H(x_τ) ≤ (return(x_∞) − return(x_0)) / τ,

so ``τ → 0`` recovers the QCLP and ``τ → ∞`` the baseline.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from advirl.attackers.base import METHODS, OccupancyAttacker, OccupancyProgram, polytope
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy
from advirl.attackers.result import AttackResult, make_result
from advirl.attackers.support import AUTO_MIN_VARS, solve_on_support
from advirl.errors import InfeasibleBudgetError
from advirl.mdp import TabularMDP
from advirl.planning import causal_entropy, feature_expectation, occupancy, policy_return

if TYPE_CHECKING:
    import cvxpy as cp


#: The QCLP's methods: the entropy programs' and, for ``τ = 0``, the certified support.
QCLP_METHODS = (*METHODS, "support")


class QCLPAttacker(OccupancyAttacker):
    """Minimise the true return, less ``τ·H``, over occupancies within ``ε`` of the expert's features.

    What it knows: the dynamics, the true reward, ``μ̂_E``, ``ε`` and ``p``. It does not
    know the defence, the learner or ``δ``.

    Args:
        entropy: ``τ ≥ 0``, the weight of the causal entropy (0: the thesis' QCLP).
        method: how the program is solved. ``"conic"``: the whole program in one conic
            solve (for ``τ > 0`` an exponential-cone program; the solver must support it).
            ``"dual"`` (``τ > 0``, ``p = 2``): soft DP and L-BFGS on its dual.
            ``"support"`` (``τ = 0``, ``p = 2``): the conic program on the support a
            smoothed dual finds, certified optimal by a dynamic-programming bound
            (:mod:`advirl.attackers.support`), and the whole program where no
            certificate comes. ``"auto"``: ``dual`` where it applies; ``support`` where
            it applies and the program has at least
            :data:`~advirl.attackers.support.AUTO_MIN_VARS` variables; else ``conic``.
        norm: the budget's norm ``p``: 1, 2 or ``inf`` (:class:`~advirl.attackers.base.OccupancyAttacker`).
        solver: the cvxpy solver of the conic programs.
        solver_options: passed to that solver.
        knowledge: ``knowledge`` and its settings (:mod:`advirl.attackers.knowledge`):
            the white box by default; else the attack is planned from estimates.
    """

    name = "qclp"

    def __init__(
        self,
        norm: float | str = 2,
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
        entropy: float = 0.0,
        method: str = "auto",
        **knowledge: Any,
    ):
        if not (entropy >= 0 and np.isfinite(entropy)):
            raise ValueError(f"attacker.entropy: the entropy weight tau must be a finite number >= 0, got {entropy}")
        if method not in QCLP_METHODS:
            raise ValueError(f"attacker.method: must be one of {QCLP_METHODS}, got {method!r}")
        super().__init__(norm=norm, solver=solver, solver_options=solver_options, **knowledge)
        if method == "dual" and (entropy == 0 or self.norm != 2.0):
            raise ValueError("attacker.method: 'dual' needs attacker.entropy > 0 and norm=2; use method=conic")
        if method == "support" and (entropy > 0 or self.norm != 2.0):
            raise ValueError("attacker.method: 'support' needs attacker.entropy = 0 and norm=2; use method=conic")
        self.entropy = float(entropy)
        self.use_dual = self.entropy > 0 and self.norm == 2.0 and method != "conic"
        self.method = method

    def objective_of(self, mdp: TabularMDP, result: AttackResult) -> float:
        """``return(π) − τ·H(π)`` in ``mdp``."""
        entropy = causal_entropy(mdp, result.policy) if self.entropy > 0 else 0.0
        return policy_return(mdp, result.policy) - self.entropy * entropy

    def _entropy_program(self, mdp: TabularMDP) -> tuple[np.ndarray, float, float]:
        # min return − τH = −max (−return + τH)
        return -mdp.reward, self.entropy, -1.0

    def _cache_key(self) -> tuple:
        return (*super()._cache_key(), self.entropy > 0)

    def _objective(self, poly: FlowPolytope, x: cp.Variable):
        import cvxpy as cp

        if self.entropy == 0:
            return cp.Minimize(poly.cost @ x), {}
        tau = cp.Parameter(nonneg=True, name="entropy")
        negative_entropy = cp.sum(cp.rel_entr(x, poly.state_sum @ x))
        return cp.Minimize(poly.cost @ x + tau * negative_entropy), {"entropy": tau}

    def _set_parameters(self, program: OccupancyProgram, rng: np.random.Generator) -> None:
        if "entropy" in program.extra:
            program.extra["entropy"].value = self.entropy

    def _on_support(self, mdp: TabularMDP) -> bool:
        if self.entropy > 0 or self.norm != 2.0:
            return False
        return self.method == "support" or (self.method == "auto" and polytope(mdp).n_vars >= AUTO_MIN_VARS)

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        if not self._on_support(mdp):
            return super()._attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)
        start = time.perf_counter()
        found = solve_on_support(mdp, polytope(mdp), mu_expert, epsilon, self.solver, self.solver_options)
        spent = time.perf_counter() - start
        if found is None:  # no certificate: the whole program, and the time of both
            result = super()._attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)
            return replace(result, solve_time=result.solve_time + spent)
        return make_result(
            attacker=self.name,
            mdp=mdp,
            policy=found.policy,
            occupancy=found.occupancy,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status="certified",
            objective=found.objective,
            solve_time=spent,
        )


class SplitAttacker(QCLPAttacker):
    """Spend the budget on a mixture: a share ``λ`` of harmful trajectories and ``1 − λ``
    of the expert's own.

    The mixture's occupancy is the convex combination ``λ·x_h + (1 − λ)·x_E`` of the
    expert's occupancy ``x_E`` and a harmful ``x_h``, so the stealth constraint on the
    mixture is the QCLP's on ``x_h`` with a shifted centre and a wider ball,

        ‖F x_h − μ'‖_p ≤ ε/λ,      μ' = (μ̂_E − (1 − λ)·μ(π_E)) / λ,

    and the harmful part solves that program (with the entropy weight ``τ``, if given).
    Its mean stays as stealthy as the QCLP's, while only a share ``λ`` of its trajectories
    carry the harm, each further from the expert's; the rest are indistinguishable from
    the expert's. Its ``objective`` is ``λ·(the harmful program's value) + (1 − λ)·return(π_E)``,
    the mixture's return when ``τ = 0``. What it knows: as :class:`QCLPAttacker`, plus the expert's policy (it can
    produce genuine expert trajectories); like it, it does not know the defence.

    Args:
        harm_share: ``λ ∈ (0, 1]``; ``1`` is the QCLP.
    """

    name = "split"

    def __init__(self, harm_share: float = 0.5, **kwargs: Any):
        if not 0 < harm_share <= 1:
            raise ValueError(f"attacker.harm_share: the harmful share lambda must lie in (0, 1], got {harm_share}")
        super().__init__(**kwargs)
        self.harm_share = float(harm_share)

    def objective_of(self, mdp: TabularMDP, result: AttackResult) -> float:
        """``λ·(the harmful part's QCLP objective) + (1 − λ)·return(the expert part)`` in ``mdp``."""
        if not result.components:  # the closest policy an estimated world allowed (knowledge)
            return super().objective_of(mdp, result)
        (lam, harm), (_, expert) = result.components
        harmful = super().objective_of(mdp, replace(result, policy=harm, components=()))
        return lam * harmful + (1 - lam) * policy_return(mdp, expert)

    def _cache_key(self) -> tuple:  # the same program as the QCLP's, with other parameters
        return (QCLPAttacker.__name__, *super()._cache_key()[1:])

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        if expert_policy is None:
            raise ValueError("the split attacker needs the expert's policy (expert_policy=...)")
        lam = self.harm_share
        mu_e = feature_expectation(mdp, expert_policy)
        centre = (mu_expert - (1 - lam) * mu_e) / lam
        try:
            harm = super()._attack(mdp, centre, epsilon / lam, expert_policy=expert_policy, rng=rng)
        except InfeasibleBudgetError as err:
            raise InfeasibleBudgetError(epsilon, lam * err.epsilon_min, self.norm) from None
        # The Markov policy of the mixed occupancy has the mixture's features and return;
        # the demonstrations are drawn from the components (AttackResult.sample).
        x = lam * harm.occupancy + (1 - lam) * occupancy(mdp, expert_policy)[1]
        objective = lam * harm.objective + (1 - lam) * policy_return(mdp, expert_policy)
        result = make_result(
            attacker=self.name,
            mdp=mdp,
            policy=policy_from_occupancy(x),
            occupancy=x,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status=harm.status,
            objective=objective,
            solve_time=harm.solve_time,
        )
        return replace(result, components=((lam, harm.policy), (1 - lam, expert_policy)))
