"""The value-minimising attack of the thesis (eq. 4.4, Algorithm 2).

    minimise_x   Σ_t γ^t Σ_{s,a} x_t(s,a) r(s)                     (the true return)
    subject to   ‖Σ_t γ^t Σ_{s,a} x_t(s,a) φ(s) − μ̂_E‖_p ≤ ε       (stealth)
                 x ≥ 0, Σ_a x_0(s,a) = p0(s),
                 Σ_a x_t(s,a) = Σ_{s',a'} P(s|s',a') x_{t-1}(s',a')  (Bellman flow)

With ``p = 2`` this is a second-order cone program (a QCLP in the thesis' words); with
``p ∈ {1, ∞}`` a linear program. The adversary's demonstrations have features close to
the expert's, so MaxEnt IRL, which only matches features, is pulled towards a reward
under which the worst occupancy in the ball looks good.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from advirl.attackers.base import OccupancyAttacker
from advirl.attackers.flow import FlowPolytope

if TYPE_CHECKING:
    import cvxpy as cp


class QCLPAttacker(OccupancyAttacker):
    """Minimise the true return over occupancies within ``ε`` of the expert's features."""

    name = "qclp"

    def _objective(self, poly: FlowPolytope, x: cp.Variable):
        import cvxpy as cp

        return cp.Minimize(poly.cost @ x), {}
