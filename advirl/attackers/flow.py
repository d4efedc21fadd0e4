"""The polytope of time-indexed occupancy measures, as sparse matrices.

A time-indexed policy ``π`` on a :class:`~advirl.mdp.TabularMDP` induces the
occupancy ``x_t(s, a) = P(s_t = s, a_t = a)``, ``t = 0..T-1``. Conversely every
``x ≥ 0`` satisfying

    Σ_a x_0(s, a) = p0(s),
    Σ_a x_t(s, a) = Σ_{s', a'} P(s | s', a') x_{t-1}(s', a'),   t = 1..T-1,

is the occupancy of the policy ``π_t(a|s) = x_t(s,a) / Σ_a x_t(s,a)`` (thesis eq. 4.6).
The pairs ``(t, s)`` that no action sequence reaches from ``p0`` by time ``t`` have
zero occupancy in every such ``x``; they are pruned, which is exact.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from advirl.mdp import TabularMDP

#: Below this state mass a policy row is undetermined by ``x`` and set uniform.
MASS_EPS = 1e-12


class FlowPolytope:
    """The pruned occupancy polytope ``{x ≥ 0 : A x = b}`` of one MDP.

    The variable vector holds ``x_t(s, a)`` for every reachable ``(t, s)`` and every
    action, ordered by ``t``, then ``s``, then ``a``.

    Attributes:
        t, s, a: index arrays giving each variable's ``(t, s, a)``.
        A, b: sparse equality constraints (one row per reachable ``(t, s)``).
        F: sparse ``(d, n)`` map from ``x`` to features, ``μ(x) = F x = Σ γ^t x_t(s,a) φ(s)``.
        cost: ``(n,)`` true discounted reward per variable, ``Σ cost·x`` is the return.
        state_sum: sparse ``(n, n)``, ``(state_sum x)_i = Σ_a x_t(s, a)`` for variable ``i``'s ``(t, s)``.
    """

    def __init__(self, mdp: TabularMDP):
        self.mdp = mdp
        T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
        mask = mdp.reachable()
        ts = np.argwhere(mask)  # (m, 2), rows ordered by t then s
        m = len(ts)
        row_of = np.full((T, S), -1)
        row_of[ts[:, 0], ts[:, 1]] = np.arange(m)

        self.t = np.repeat(ts[:, 0], A)
        self.s = np.repeat(ts[:, 1], A)
        self.a = np.tile(np.arange(A), m)
        n = len(self.t)
        own_row = np.repeat(np.arange(m), A)

        # Outflow: +x_t(s, a) in the row of (t, s).
        out = sp.csr_matrix((np.ones(n), (own_row, np.arange(n))), shape=(m, n))
        # Inflow: -P(s'|s, a) x_t(s, a) in the row of (t+1, s'), for t < T-1.
        succ = mdp.transitions[self.s * A + self.a].tocoo()  # (n, S)
        var, nxt, prob = succ.row, succ.col, succ.data
        keep = self.t[var] < T - 1
        var, nxt, prob = var[keep], nxt[keep], prob[keep]
        inflow = sp.csr_matrix((-prob, (row_of[self.t[var] + 1, nxt], var)), shape=(m, n))
        self.A = (out + inflow).tocsr()
        self.b = np.where(ts[:, 0] == 0, mdp.initial[ts[:, 1]], 0.0)

        weight = mdp.discounts[self.t]
        self.F = (mdp.features_t_sparse.tocsc()[:, self.s] @ sp.diags(weight)).tocsr()  # sparse: d can be S
        self.cost = weight * mdp.reward[self.s]
        self.state_sum = (out.T @ out).tocsr()

    @property
    def n_vars(self) -> int:
        return len(self.t)

    def to_full(self, x: np.ndarray) -> np.ndarray:
        """Scatter a variable vector into a ``(T, S, A)`` occupancy (zeros where pruned)."""
        full = np.zeros((self.mdp.horizon, self.mdp.n_states, self.mdp.n_actions))
        full[self.t, self.s, self.a] = x
        return full

    def from_full(self, occupancy: np.ndarray) -> np.ndarray:
        """Gather the variable vector from a ``(T, S, A)`` occupancy."""
        return np.asarray(occupancy)[self.t, self.s, self.a]


def policy_from_occupancy(x: np.ndarray) -> np.ndarray:
    """``π_t(a|s) = x_t(s,a) / Σ_a x_t(s,a)`` where that sum exceeds ``MASS_EPS``, else uniform."""
    x = np.clip(x, 0.0, None)
    mass = x.sum(axis=2, keepdims=True)
    uniform = np.full_like(x, 1.0 / x.shape[2])
    return np.where(mass > MASS_EPS, x / np.where(mass > MASS_EPS, mass, 1.0), uniform)
