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
  L-BFGS (:mod:`advirl.attackers.dual` with ``q = 0, τ = 1``). Both raise
  :class:`~advirl.errors.InfeasibleBudgetError` below ``ε_min``.
* ``random_objective``: minimise a random linear objective ``c·x`` over the same set,
  with ``c_t(s,a)`` drawn i.i.d. standard normal from the adversary's random stream —
  a random vertex-like point of the feasible set, different for every seed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from advirl.attackers.base import METHODS, OccupancyAttacker, OccupancyProgram
from advirl.attackers.flow import FlowPolytope
from advirl.mdp import TabularMDP

if TYPE_CHECKING:
    import cvxpy as cp

MODES = ("max_entropy", "random_objective")


class RandomAttacker(OccupancyAttacker):
    """Constrained random demonstrations within ``ε`` of the expert's features.

    What it knows: the dynamics, ``μ̂_E``, ``ε`` and ``p``; not the true reward, the
    defence, the learner or ``δ``.
    """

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

    def _entropy_program(self, mdp: TabularMDP) -> tuple[np.ndarray, float, float]:
        return np.zeros(mdp.n_states), 1.0, 1.0  # max H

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
