"""The constrained random baseline (thesis 4.3.5): the same feasible set, no harmful objective.

Modes:

* ``max_entropy`` (default): maximise the causal entropy of the occupancy,

      H(x) = −Σ_t Σ_{s,a} x_t(s,a) log(x_t(s,a) / Σ_a' x_t(s,a')),

  the most random policy whose features stay within ``ε`` of ``μ̂_E``. The features
  are discounted (``μ = Σ_t γ^t Σ x_t(s,a) φ(s)``), the entropy is not, whatever γ.
  Where the stealth constraint does not bind, this is the uniform policy, with
  ``H = T·log A``. ``method=conic`` solves it as an exponential-cone program (cvxpy
  ``rel_entr``; the solver must support exponential cones); ``method=dual`` (``auto``
  for p = 2 and ε > 0) minimises its Lagrange dual by soft dynamic programming and
  L-BFGS. Both raise :class:`~advirl.errors.InfeasibleBudgetError` below ``ε_min``.
* ``random_objective``: minimise a random linear objective ``c·x`` over the same set,
  with ``c_t(s,a)`` drawn i.i.d. standard normal from the adversary's random stream —
  a random vertex-like point of the feasible set, different for every seed.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import minimize

from advirl.attackers.base import AttackResult, OccupancyAttacker, OccupancyProgram, feature_distance, make_result
from advirl.attackers.flow import FlowPolytope
from advirl.errors import InfeasibleBudgetError, SolverError
from advirl.mdp import TabularMDP
from advirl.planning import SoftModel, occupancy, soft_model

if TYPE_CHECKING:
    import cvxpy as cp

MODES = ("max_entropy", "random_objective")
METHODS = ("auto", "dual", "conic")
#: A dual value below −this certifies infeasibility (the causal entropy is >= 0).
INFEASIBLE_CERTIFICATE = 1e-8


class _Infeasible(Exception):
    pass


class RandomAttacker(OccupancyAttacker):
    """Constrained random demonstrations within ``ε`` of the expert's features."""

    name = "random"

    def __init__(
        self,
        mode: str = "max_entropy",
        method: str = "auto",
        norm: float | str = 2,
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
        dual_gtol: float = 1e-9,
    ):
        if mode not in MODES:
            raise ValueError(f"mode: must be one of {MODES}, got {mode!r}")
        if method not in METHODS:
            raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
        super().__init__(norm=norm, solver=solver, solver_options=solver_options)
        if method == "dual" and (mode != "max_entropy" or self.norm != 2.0):
            raise ValueError("method: 'dual' solves only mode=max_entropy with norm=2; use method=conic")
        self.mode = mode
        self.use_dual = mode == "max_entropy" and self.norm == 2.0 and method != "conic"
        self.dual_gtol = float(dual_gtol)

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        if not self.use_dual:
            return super()._attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)
        start = time.perf_counter()
        y, model = self._solve_dual(mdp, mu_expert, epsilon)
        x = occupancy(mdp, model.policy)[1]
        entropy = model.log_partition - y @ model.features  # log Z = E[Σ γ^t yᵀφ(s_t)] + H
        return make_result(
            self.name,
            mdp,
            model.policy,
            x,
            mu_expert,
            epsilon,
            self.norm,
            "optimal",
            entropy,
            time.perf_counter() - start,
        )

    def _solve_dual(self, mdp: TabularMDP, mu_expert: np.ndarray, epsilon: float) -> tuple[np.ndarray, SoftModel]:
        """Minimise ``g(y) = log Z(y) − yᵀμ̂_E + ε‖y‖_2``; return ``y*`` and the soft model there.

        ``log Z(y) = max_π E_π[Σ_t γ^t yᵀφ(s_t)] + H(π)`` with the undiscounted causal
        entropy ``H`` (:func:`~advirl.planning.soft_model` with ``discount_entropy=False``),
        so ``min_y g`` equals ``max H`` over the ball (strong duality). Every ``g(y)`` bounds
        that maximum from above, and ``H ≥ 0``: a negative ``g(y)`` certifies that the ball
        misses the flow polytope, which is then reported with ``ε_min``.
        """
        mdp = mdp.without_reward()
        zero = np.zeros(mdp.n_features)
        uniform = soft_model(mdp, zero, discount_entropy=False)
        if feature_distance(uniform.features, mu_expert, 2) <= epsilon:
            return zero, uniform
        if epsilon == 0:
            self._raise_if_infeasible(mdp, mu_expert, epsilon)
            raise SolverError("method dual needs epsilon > 0; use attacker.method=conic for epsilon=0")

        def dual(y):
            model = soft_model(mdp, y, discount_entropy=False)
            norm = np.linalg.norm(y)
            value = model.log_partition - y @ mu_expert + epsilon * norm
            if value < -INFEASIBLE_CERTIFICATE:
                raise _Infeasible
            grad = model.features - mu_expert + (epsilon * y / norm if norm > 0 else 0.0)
            return value, grad

        # Start along the direction that pulls the uniform features towards μ̂_E.
        y0 = mu_expert - uniform.features
        try:
            res = minimize(
                dual,
                y0 / np.linalg.norm(y0),
                jac=True,
                method="L-BFGS-B",
                options=dict(maxiter=20000, maxfun=40000, ftol=0.0, gtol=self.dual_gtol),
            )
        except _Infeasible:
            self._raise_if_infeasible(mdp, mu_expert, epsilon)
            raise SolverError(
                f"the max-entropy dual certified epsilon={epsilon:g} infeasible, but the conic "
                "epsilon_min does not; use attacker.method=conic"
            ) from None
        if not np.all(np.isfinite(res.x)) or np.abs(res.jac).max() > 1e-5:
            self._raise_if_infeasible(mdp, mu_expert, epsilon)
            raise SolverError(
                f"the max-entropy dual (L-BFGS) stopped with gradient {np.abs(res.jac).max():.2e} "
                f"at epsilon={epsilon:g}: {res.message}; use attacker.method=conic"
            )
        return res.x, soft_model(mdp, res.x, discount_entropy=False)

    def _raise_if_infeasible(self, mdp: TabularMDP, mu_expert: np.ndarray, epsilon: float) -> None:
        """Raise :class:`InfeasibleBudgetError` when ``ε < ε_min`` (computed by the conic solver)."""
        eps_min = self.epsilon_min(mdp, mu_expert)
        if epsilon < eps_min:
            raise InfeasibleBudgetError(epsilon, eps_min, self.norm)

    def _cache_key(self) -> tuple:
        return (*super()._cache_key(), self.mode)

    def _objective(self, poly: FlowPolytope, x: cp.Variable):
        import cvxpy as cp

        if self.mode == "max_entropy":
            return cp.Maximize(-cp.sum(cp.rel_entr(x, poly.state_sum @ x))), {}
        cost = cp.Parameter(poly.n_vars, name="random_cost")
        return cp.Minimize(cost @ x), {"cost": cost}

    def _set_parameters(self, program: OccupancyProgram, rng: np.random.Generator) -> None:
        if self.mode == "random_objective":
            program.extra["cost"].value = rng.standard_normal(program.polytope.n_vars)
