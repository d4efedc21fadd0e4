"""The finite-horizon tabular MDP that every stage of advirl works on.

Conventions (shared by the planner, the attacker, the learner and the evaluator):

* Horizon ``T``: a trajectory is states ``s_0..s_T`` and actions ``a_0..a_{T-1}``.
* Rewards are state rewards ``r(s) = φ(s)ᵀw*``; a return sums the reward of the state
  acted in, ``G = Σ_{t=0}^{T-1} γ^t r(s_t)``, and feature counts likewise
  ``φ(τ) = Σ_{t=0}^{T-1} γ^t φ(s_t)``.
* Transitions ``P(s' | s, a)``, held sparse, row ``s·A + a``; every row sums to one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

#: Tolerance on probability rows summing to one.
PROB_ATOL = 1e-8

#: Cell kinds a grid world may hold, as they are written in an ASCII layout.
CELL_KINDS = {
    "#": "wall",
    ".": "floor",
    "S": "start",
    "G": "goal",
    "C": "cliff",
    "B": "hazard",
}


@dataclass(frozen=True)
class GridInfo:
    """What a plot needs to draw a grid world.

    Attributes:
        layout: the ASCII map, one string per row, with the characters of
            :data:`CELL_KINDS`.
        cells: ``(S, 2)`` int array, the ``(row, col)`` of each state.
    """

    layout: tuple[str, ...]
    cells: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.layout), len(self.layout[0])

    def to_grid(self, values: np.ndarray, fill: float = np.nan) -> np.ndarray:
        """Scatter a per-state vector onto the ``(rows, cols)`` grid; walls get ``fill``."""
        grid = np.full(self.shape, fill, dtype=float)
        grid[self.cells[:, 0], self.cells[:, 1]] = values
        return grid


def _first_bad_index(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _transitions_csr(transitions: np.ndarray | sp.spmatrix) -> sp.csr_matrix:
    """Check the dynamics and return them as a canonical CSR ``(S·A, S)`` matrix (sorted,
    summed duplicates, no stored zeros), whichever form they came in."""
    if sp.issparse(transitions):
        P = sp.csr_matrix(transitions, dtype=float, copy=True)
        if P.shape[1] == 0 or P.shape[0] == 0 or P.shape[0] % P.shape[1]:
            raise ValueError(f"transitions: a sparse matrix must have shape (S·A, S), row s·A + a; got {P.shape}")
    else:
        dense = np.asarray(transitions, dtype=float)
        if dense.ndim != 3 or dense.shape[0] != dense.shape[2] or dense.shape[0] == 0 or dense.shape[1] == 0:
            raise ValueError(f"transitions: expected shape (S, A, S), got {dense.shape}")
        P = sp.csr_matrix(dense.reshape(-1, dense.shape[2]))
    P.sum_duplicates()
    P.eliminate_zeros()
    S = P.shape[1]
    A = P.shape[0] // S

    def where(k: int) -> tuple[int, int, int]:
        row = int(np.searchsorted(P.indptr, k, side="right")) - 1
        return (*divmod(row, A), int(P.indices[k]))

    if not np.all(np.isfinite(P.data)):
        raise ValueError(f"transitions: non-finite entry at (s, a, s')={where(int(np.argmin(np.isfinite(P.data))))}")
    if np.any(P.data < 0):
        raise ValueError(f"transitions: negative probability at (s, a, s')={where(int(np.argmax(P.data < 0)))}")
    sums = np.asarray(P.sum(axis=1)).ravel()
    bad = np.abs(sums - 1.0) > PROB_ATOL
    if bad.any():
        s, a = divmod(int(np.argmax(bad)), A)
        raise ValueError(
            f"transitions: row (s={s}, a={a}) sums to {sums[s * A + a]:.10g}, not 1 (tolerance {PROB_ATOL:g})"
        )
    for part in (P.data, P.indices, P.indptr):
        part.setflags(write=False)
    return P


def summed_over_actions(transitions: sp.csr_matrix) -> sp.csr_matrix:
    """``Σ_a P(s' | s, a)`` as a sparse ``(S, S)`` matrix, from the ``(S·A, S)`` rows: a
    state's rows ``s·A .. s·A + A − 1`` are contiguous, so every ``A``-th row pointer
    starts its row (duplicate columns stand for their sum)."""
    S = transitions.shape[1]
    A = transitions.shape[0] // S
    return sp.csr_matrix(
        (transitions.data, transitions.indices, np.ascontiguousarray(transitions.indptr[::A])), shape=(S, S)
    )


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A finite-horizon MDP with state features and a linear true reward.

    Attributes:
        transitions: ``P(s' | s, a)``, held as a sparse CSR ``(S·A, S)`` matrix whose row
            ``s·A + a`` is ``P(· | s, a)``. It may be given so, or as a dense ``(S, A, S)``
            array ``P[s, a, s']``; a grid's rows have a few successors each, while a dense
            array grows as ``S²·A`` (3.2 GB at ``S = 10⁴``).
        initial: ``(S,)`` start distribution ``p0``.
        horizon: ``T >= 1``, the number of actions in an episode.
        features: ``(S, d)`` state features ``φ``.
        reward_weights: ``(d,)`` true weights ``w*``; the true reward is ``φ w*``.
        discount: ``γ`` in ``(0, 1]``; ``1`` (undiscounted) by default.
        grid: drawing information, or ``None`` for a non-grid MDP.
        name: a label for logs and figures.

    Raises:
        ValueError: on any malformed field; the message names the field and the
            first offending index.
    """

    transitions: sp.csr_matrix
    initial: np.ndarray
    horizon: int
    features: np.ndarray
    reward_weights: np.ndarray
    discount: float = 1.0
    grid: GridInfo | None = None
    name: str = "mdp"
    _transitions_by_action: sp.csr_matrix = field(init=False, repr=False)
    _inflow_by_action: sp.csr_matrix = field(init=False, repr=False)
    _features_t_sparse: sp.csr_matrix = field(init=False, repr=False)
    _initial_sparse: sp.csr_matrix = field(init=False, repr=False)
    _reachable: np.ndarray | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        P = _transitions_csr(self.transitions)
        S = P.shape[1]
        A = P.shape[0] // S

        p0 = np.asarray(self.initial, dtype=float)
        if p0.shape != (S,):
            raise ValueError(f"initial: expected shape ({S},), got {p0.shape}")
        if not np.all(np.isfinite(p0)) or np.any(p0 < 0):
            raise ValueError(f"initial: negative or non-finite probability at s={_first_bad_index(~(p0 >= 0))[0]}")
        if abs(p0.sum() - 1.0) > PROB_ATOL:
            raise ValueError(f"initial: sums to {p0.sum():.10g}, not 1")

        if isinstance(self.horizon, bool) or not float(self.horizon).is_integer() or self.horizon < 1:
            raise ValueError(f"horizon: must be an integer >= 1, got {self.horizon!r}")
        if not (0.0 < float(self.discount) <= 1.0):
            raise ValueError(f"discount: must lie in (0, 1], got {self.discount!r}")

        phi = np.asarray(self.features, dtype=float)
        if phi.ndim != 2 or phi.shape[0] != S or phi.shape[1] == 0:
            raise ValueError(f"features: expected shape ({S}, d), got {phi.shape}")
        if not np.all(np.isfinite(phi)):
            raise ValueError(f"features: non-finite entry at (s, k)={_first_bad_index(~np.isfinite(phi))}")
        w = np.asarray(self.reward_weights, dtype=float)
        if w.shape != (phi.shape[1],):
            raise ValueError(f"reward_weights: expected shape ({phi.shape[1]},), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError(f"reward_weights: non-finite entry at k={_first_bad_index(~np.isfinite(w))[0]}")

        if self.grid is not None and self.grid.cells.shape != (S, 2):
            raise ValueError(f"grid.cells: expected shape ({S}, 2), got {self.grid.cells.shape}")

        for name, value in [("initial", p0), ("features", phi), ("reward_weights", w)]:
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "transitions", P)
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "discount", float(self.discount))
        by_action = P[np.arange(S * A).reshape(S, A).T.ravel()]  # row a·S + s is P's row s·A + a
        object.__setattr__(self, "_transitions_by_action", by_action)
        object.__setattr__(self, "_inflow_by_action", by_action.T.tocsr())
        object.__setattr__(self, "_features_t_sparse", sp.csr_matrix(phi.T))
        object.__setattr__(self, "_initial_sparse", sp.csr_matrix(p0[None]))

    def __getstate__(self) -> dict:
        # The reachability mask is a cache filled on first use, not content: without it the
        # pickle, and so joblib's hash of an MDP argument (the attack cache's key), is the
        # same before and after a world has been used.
        return {**self.__dict__, "_reachable": None}

    @property
    def n_states(self) -> int:
        return self.transitions.shape[1]

    @property
    def n_actions(self) -> int:
        return self.transitions.shape[0] // self.transitions.shape[1]

    @property
    def n_features(self) -> int:
        return self.features.shape[1]

    @property
    def reward(self) -> np.ndarray:
        """True state reward ``r(s) = φ(s)ᵀw*``, shape ``(S,)``."""
        return self.features @ self.reward_weights

    def dense_transitions(self) -> np.ndarray:
        """``P[s, a, s']`` as a new dense ``(S, A, S)`` array, for small worlds."""
        S, A = self.n_states, self.n_actions
        return self.transitions.toarray().reshape(S, A, S)

    @property
    def transitions_by_action(self) -> sp.csr_matrix:
        """Transitions as a sparse ``(A·S, S)`` matrix, row ``a·S + s``: backups in the
        action-major layout ``(A, S)``, whose reductions over actions run along rows."""
        return self._transitions_by_action

    @property
    def inflow_by_action(self) -> sp.csr_matrix:
        """The transpose ``(S, A·S)`` of :attr:`transitions_by_action`, for pushing
        occupancies held action-major forward: ``D' = Pᵀ x``."""
        return self._inflow_by_action

    @property
    def features_t_sparse(self) -> sp.csr_matrix:
        """``φᵀ`` as a sparse ``(d, S)`` matrix: products with a batch of columns whose sums
        run in the same order for any batch size (a dense BLAS product need not)."""
        return self._features_t_sparse

    @property
    def initial_sparse(self) -> sp.csr_matrix:
        """``p0`` as a sparse ``(1, S)`` row, for the same reason as :attr:`features_t_sparse`."""
        return self._initial_sparse

    def reachable(self) -> np.ndarray:
        """Boolean ``(T, S)``: can ``s`` be occupied at time ``t``, by some action sequence
        from ``p0``? Computed once per MDP."""
        if self._reachable is not None:
            return self._reachable
        step_back = summed_over_actions(self.transitions).T.tocsr()  # (S', S): some action leads s → s'
        mask = np.zeros((self.horizon, self.n_states), dtype=bool)
        mask[0] = self.initial > 0
        for t in range(1, self.horizon):
            mask[t] = (step_back @ mask[t - 1].astype(float)) > 0
        mask.setflags(write=False)
        object.__setattr__(self, "_reachable", mask)
        return mask

    @property
    def discounts(self) -> np.ndarray:
        """``γ^t`` for ``t = 0..T-1``."""
        return self.discount ** np.arange(self.horizon)

    def fingerprint(self) -> str:
        """A content hash of everything that determines results: dynamics, start, horizon,
        discount, features and true reward (not the name or the drawing information)."""
        h = hashlib.sha256()
        P = self.transitions  # canonical, so one MDP has one hash whichever form it was given in
        h.update(f"{P.shape}".encode())
        arrays = (P.indptr.astype(np.int64), P.indices.astype(np.int64), P.data)
        for arr in (*arrays, self.initial, self.features, self.reward_weights):
            h.update(f"{arr.shape}".encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(f"{self.horizon}/{self.discount!r}".encode())
        return h.hexdigest()

    def without_reward(self) -> TabularMDP:
        """The same dynamics and features with ``w* = 0``: what a learner may see."""
        return TabularMDP(
            self.transitions,
            self.initial,
            self.horizon,
            self.features,
            np.zeros_like(self.reward_weights),
            self.discount,
            self.grid,
            self.name,
        )
