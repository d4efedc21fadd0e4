"""The thesis' QCLP solved on a small support, with a certificate of optimality.

On the full occupancy polytope an interior-point solver pays for the fill-in of its
factorisation: the features couple every time step of a state, the flow couples
consecutive steps, and the optimum uses a small share of the variables (Four Rooms:
~3000 of 35k). Here the program

    minimise_x  c·x   subject to  x ∈ flow polytope,  ‖F x − μ̂_E‖_2 ≤ ε

is solved on a support, and the answer is certified by weak duality:

1. **Smoothed dual.** The entropy-regularised program at a small temperature ``τ_s``
   (:mod:`advirl.attackers.dual`) gives a soft policy close to the optimum. Its
   occupancy above :data:`SUPPORT_THRESHOLD`, together with the columns of step 3 at
   its dual variable, is the first support.
2. **Restricted program.** The conic program with ``x = 0`` off the support, with an
   elastic ball ``‖F x − μ̂_E‖ ≤ ε(1 − m) + e`` (``m``: :data:`BALL_MARGIN`; ``e ≥ 0`` at
   a price ``M·e``), so it is feasible whatever the support. Its multiplier ``z`` of ``F x − μ̂_E`` comes back with it.
3. **Certificate and pricing.** For every ``z``, weak duality bounds the optimum,

       OPT ≥ L(z) = min_{x ∈ flow} (c + Fᵀz)·x − zᵀμ̂_E − ε‖z‖_2,

   and the minimum is one finite-horizon value iteration on the state reward ``r + φz``.
   The answer is the Markov policy of the restricted ``x`` (eq. 4.6): its own occupancy
   conserves flow exactly, and where its features lie within ``ε`` (to
   :data:`FEASIBILITY_RTOL`) its return ``c·x`` bounds the optimum from above, so
   ``c·x − L(z)`` bounds its suboptimality. Below :data:`CERTIFIED_RTOL` (relative) it
   is returned; otherwise the minimiser's columns join the support and step 2 repeats.
   This is column generation, with the dynamic programme as its pricing problem.

   The optimum is highly degenerate (Four Rooms at ε = 1: the interior-point answer
   spreads over ~15k variables, the support's over ~3k, at the same value), and a
   multiplier ``z`` that prices only the support's columns leaves ``L(z)`` short of the
   optimum by a little everywhere. Each round therefore also prices in the *near-greedy*
   columns: those whose reduced cost ``Q_t(s,a) − V_t(s)`` under ``c + Fᵀz`` is within
   :data:`NEAR_GREEDY` of the current gap, at the pairs that such actions reach from
   ``p0``. By the reduced-cost identity ``c·x ≥ L(z) + Σ (Q − V)·x`` for every feasible
   ``x``, a column far above the gap carries little of any optimum. While the gap is
   large, that share of it would price in most of the polytope; the margin is capped at
   :data:`NEAR_GREEDY_CAP` of the answer's return, and shrunk until a round at most
   doubles the support.

After :data:`MAX_ROUNDS` uncertified rounds, or where the smoothed dual fails, the
caller solves the full program instead: the answer is the same to the certificate's
tolerance either way, and never less exact than the full program's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from advirl.attackers.dual import DualNotConverged, InfeasibleCertificate, solve_entropy_dual
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy
from advirl.attackers.kkt import clarabel_options
from advirl.mdp import TabularMDP
from advirl.planning import occupancy, value_iteration

#: The smoothing temperature, as a share of the reward's range ``max r − min r``.
SMOOTHING = 0.025
#: Gradient tolerance of the smoothed dual: it only has to find the support.
SMOOTHING_GTOL = 1e-3
#: Occupancy of the smoothed policy above which a variable is in the first support.
SUPPORT_THRESHOLD = 1e-4
#: The certified suboptimality ``c·x − L(z)`` allowed, relative to ``max(1, |c·x|)``.
CERTIFIED_RTOL = 1e-6
#: How far outside the ball the answer's features may lie, relative to ``ε`` (the
#: feasibility standard every attack is tested to).
FEASIBILITY_RTOL = 1e-6
#: The restricted program's ball is shrunk by this share of ``ε``: its interior-point
#: answer is feasible to the solver's tolerance only (up to ~2e-7 of ``ε`` outside, seen
#: on Four Rooms at ε = 1), and the margin keeps the answer's own features at or inside
#: the ball. Its cost, about ``‖z‖·ε·BALL_MARGIN``, is far inside :data:`CERTIFIED_RTOL`.
BALL_MARGIN = 1e-7
#: Restricted solves before the caller falls back to the full program.
MAX_ROUNDS = 16
#: Columns whose reduced cost is within this share of the gap ``c·x − L(z)`` join the support ...
NEAR_GREEDY = 0.3
#: ... or within this share of ``max(1, |c·x|)``, whichever is smaller. Measured against
#: 0.02 of the gap uncapped, on Four Rooms at ε = 1 and the open grid N = 32 (T = 64,
#: ε = 5): 4 rounds instead of 7, and 3 instead of 5.
NEAR_GREEDY_CAP = 1e-4
#: ... and cut by 4 at a time (down to :data:`CERTIFIED_RTOL`) until it adds at most this many
#: columns per column of the support: a degenerate optimum can put most of the polytope
#: within the margin (the open grid at N = 100, T = 200: 2.0M new columns on a support of
#: 0.3M, in its third round).
MAX_GROWTH = 1.0
#: ``method=auto`` solves on a support from this many variables: below it one conic solve
#: of the whole program is faster (docs/performance.md, "The attack on a certified support").
AUTO_MIN_VARS = 5000


@dataclass(frozen=True)
class SupportSolution:
    """A certified answer.

    Attributes:
        policy: the Markov policy of the restricted program's occupancy (eq. 4.6).
        occupancy: that policy's own occupancy ``(T, S, A)``: flow is conserved exactly.
        objective: its return ``c·x``, an upper bound on the optimum.
        lower_bound: ``L(z)``, a lower bound on it.
        rounds: restricted solves.
        support: the final support's size.
    """

    policy: np.ndarray
    occupancy: np.ndarray
    objective: float
    lower_bound: float
    rounds: int
    support: int


def lagrangian_bound(
    mdp: TabularMDP,
    poly: FlowPolytope,
    mu_expert: np.ndarray,
    epsilon: float,
    z: np.ndarray,
    support: np.ndarray,
    objective: float | None = None,
    reward: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """``L(z)`` of the module docstring, and the columns to price in: the variables the
    minimising policy visits, and its action at every ``(t, s)`` that ``support`` (a
    boolean over variables) already reaches; given the current answer's ``objective``,
    also the near-greedy columns within ``min(NEAR_GREEDY·(objective − L(z)),
    NEAR_GREEDY_CAP·max(1, |objective|))``, that margin divided by 4 until they number
    at most :data:`MAX_GROWTH` times ``support``'s columns. ``reward``: the state reward
    whose return is minimised, the true one by default."""
    state_cost = (mdp.reward if reward is None else reward) + mdp.features @ z
    plan = value_iteration(mdp, -state_cost)  # maximising −cost is minimising cost
    dp_min = -float(mdp.initial @ plan.values[0])
    bound = dp_min - float(z @ mu_expert) - epsilon * float(np.linalg.norm(z))
    best = poly.from_full(plan.policy) > 0
    reached = np.zeros((mdp.horizon, mdp.n_states), dtype=bool)
    reached[poly.t[support], poly.s[support]] = True
    priced = (poly.from_full(occupancy(mdp, plan.policy)[1]) > 0) | (best & reached[poly.t, poly.s])
    if objective is not None and objective > bound:
        scale = max(1.0, abs(objective))
        within = min(NEAR_GREEDY * (objective - bound), NEAR_GREEDY_CAP * scale)
        near = poly.from_full(_near_greedy(mdp, plan.values, -state_cost, within))
        while (near & ~support).sum() > MAX_GROWTH * support.sum() and within > CERTIFIED_RTOL * scale:
            within /= 4
            near = poly.from_full(_near_greedy(mdp, plan.values, -state_cost, within))
        priced |= near
    return bound, priced


def _near_greedy(mdp: TabularMDP, values: np.ndarray, reward: np.ndarray, within: float) -> np.ndarray:
    """``(T, S, A)``: the actions within ``within`` of the best under the optimal ``values``
    of ``reward``, at the pairs that these actions reach from ``p0``."""
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    successors = (mdp.transitions_by_action @ values[1:].T).reshape(A, S, T).transpose(2, 1, 0)
    q = reward[None, :, None] + mdp.discount * successors
    near = values[:-1, :, None] - q <= within
    reach = np.zeros((T, S), dtype=bool)
    reach[0] = mdp.initial > 0
    for t in range(T - 1):
        taken = (reach[t][:, None] & near[t]).T.reshape(-1)  # action-major, as inflow_by_action
        reach[t + 1] = mdp.inflow_by_action @ taken.astype(float) > 0
    return near & reach[:, :, None]


def solve_on_support(
    mdp: TabularMDP,
    poly: FlowPolytope,
    mu_expert: np.ndarray,
    epsilon: float,
    solver: str,
    solver_options: dict[str, Any],
    reward: np.ndarray | None = None,
) -> SupportSolution | None:
    """The certified answer of the module docstring, or ``None`` where it was not reached
    (the smoothed dual failed, a restricted solve failed, or :data:`MAX_ROUNDS` passed).
    ``reward``: the state reward whose return is minimised, the true one by default (the
    learner-aware attack's linear steps minimise others)."""
    reward = mdp.reward if reward is None else np.asarray(reward, dtype=float)
    cost = mdp.discounts[poly.t] * reward[poly.s]
    span = float(np.ptp(reward))
    try:
        smooth = solve_entropy_dual(mdp, mu_expert, epsilon, -reward, SMOOTHING * max(span, 1e-12), SMOOTHING_GTOL)
    except (InfeasibleCertificate, DualNotConverged):
        return None
    keep = poly.from_full(occupancy(mdp, smooth.model.policy)[1]) > SUPPORT_THRESHOLD
    # The smoothed program maximises −return, so its multiplier is −z of this one's.
    keep |= lagrangian_bound(mdp, poly, mu_expert, epsilon, -smooth.z, keep, reward=reward)[1]
    # The price of the slack exceeds any multiplier near the smoothed one: at the optimum e = 0.
    penalty = 100.0 * max(1.0, float(np.linalg.norm(smooth.z)))
    for rounds in range(1, MAX_ROUNDS + 1):
        solved = _restricted(poly, cost, keep, mu_expert, epsilon, penalty, solver, solver_options)
        if solved is None:
            return None
        x, z = solved
        # The interior-point x is feasible to the solver's tolerance only; its policy's own
        # occupancy is exactly on the polytope, so its return bounds the optimum from above.
        policy = policy_from_occupancy(poly.to_full(x))
        exact = occupancy(mdp, policy)[1]
        on_polytope = poly.from_full(exact)
        objective = float(cost @ on_polytope)
        bound, priced = lagrangian_bound(mdp, poly, mu_expert, epsilon, z, x > 0, objective, reward)
        inside = np.linalg.norm(poly.F @ on_polytope - mu_expert) <= epsilon * (1 + FEASIBILITY_RTOL)
        if inside and objective - bound <= CERTIFIED_RTOL * max(1.0, abs(objective)):
            return SupportSolution(policy, exact, objective, bound, rounds, int(keep.sum()))
        if not (priced & ~keep).any():
            penalty *= 10  # the support holds the minimiser: only the slack's price can be short
        keep |= priced
    return None


def _restricted(
    poly: FlowPolytope,
    cost: np.ndarray,
    keep: np.ndarray,
    mu_expert: np.ndarray,
    epsilon: float,
    penalty: float,
    solver: str,
    solver_options: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray] | None:
    """Step 2: ``(x, z)`` of the restricted elastic program of ``cost`` per variable, or
    ``None`` if the solver did not end optimal."""
    import cvxpy as cp

    columns = np.flatnonzero(keep)
    flow = poly.A[:, columns].tocsr()
    rows = np.flatnonzero((np.diff(flow.indptr) > 0) | (poly.b != 0))  # an empty row with b = 0 says 0 = 0
    x = cp.Variable(len(columns), nonneg=True)
    slack = cp.Variable(nonneg=True)
    deviation = cp.Variable(poly.F.shape[0])
    link = deviation == poly.F[:, columns] @ x - mu_expert
    problem = cp.Problem(
        cp.Minimize(cost[columns] @ x + penalty * slack),
        [flow[rows] @ x == poly.b[rows], link, cp.norm(deviation, 2) <= epsilon * (1 - BALL_MARGIN) + slack],
    )
    try:
        problem.solve(solver=solver, **clarabel_options(solver, solver_options, len(columns)))
    except cp.SolverError:
        return None
    if problem.status != cp.OPTIMAL or x.value is None:
        return None
    full = np.zeros(poly.n_vars)
    full[columns] = np.clip(x.value, 0.0, None)
    return full, -np.asarray(link.dual_value, dtype=float)
