"""Demonstrations: sampling, feature counts, returns and contamination mixing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from advirl.mdp import TabularMDP
from advirl.planning import check_policy


@dataclass(frozen=True)
class Trajectories:
    """``N`` trajectories: ``states`` ``(N, T+1)`` and ``actions`` ``(N, T)``, as ints."""

    states: np.ndarray
    actions: np.ndarray

    def __post_init__(self) -> None:
        states = np.asarray(self.states)
        actions = np.asarray(self.actions)
        if states.ndim != 2 or actions.ndim != 2 or states.shape != (actions.shape[0], actions.shape[1] + 1):
            raise ValueError(
                f"Trajectories: states must be (N, T+1) and actions (N, T), got {states.shape} and {actions.shape}"
            )
        if not (np.issubdtype(states.dtype, np.integer) and np.issubdtype(actions.dtype, np.integer)):
            raise ValueError("Trajectories: states and actions must be integer arrays")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    def __getitem__(self, index) -> Trajectories:
        return Trajectories(self.states[index], self.actions[index])

    @staticmethod
    def concatenate(*parts: Trajectories) -> Trajectories:
        return Trajectories(np.concatenate([p.states for p in parts]), np.concatenate([p.actions for p in parts]))


def _sample_rows(cdf: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per row of an ``(N, K)`` array of cumulative probabilities."""
    u = rng.random((cdf.shape[0],))
    return np.minimum((cdf < u[:, None] * cdf[:, -1:]).sum(axis=1), cdf.shape[1] - 1)


def sample_trajectories(mdp: TabularMDP, policy: np.ndarray, n: int, rng: np.random.Generator) -> Trajectories:
    """Roll out ``n`` episodes of a time-indexed policy, all episodes at once.

    Draws use inverse-CDF sampling from ``rng``, in a fixed order (start states, then
    per step actions and next states), so a seeded generator gives identical data.
    """
    if n < 1:
        raise ValueError(f"n: the number of trajectories must be >= 1, got {n}")
    pi = check_policy(mdp, policy)
    T = mdp.horizon
    policy_cdf = np.cumsum(pi, axis=2)
    successors, successor_cdf, last = _successor_cdf(mdp)
    states = np.empty((n, T + 1), dtype=np.int64)
    actions = np.empty((n, T), dtype=np.int64)
    states[:, 0] = _sample_rows(np.broadcast_to(np.cumsum(mdp.initial), (n, mdp.n_states)), rng)
    for t in range(T):
        s = states[:, t]
        actions[:, t] = _sample_rows(policy_cdf[t, s], rng)
        rows = s * mdp.n_actions + actions[:, t]
        drawn = np.minimum(_sample_rows(successor_cdf[rows], rng), last[rows])
        states[:, t + 1] = successors[rows, drawn]
    return Trajectories(states, actions)


def _successor_cdf(mdp: TabularMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row ``s·A + a`` of the transitions as its successors and their cumulative
    probabilities, padded to the longest row ``K`` (``(S·A, K)`` each; padding: successor 0
    at the row's total), and each row's last real position.

    A draw over the successors lands on the same state as over the dense row: the partial
    sums at the successors are the dense row's (adding a zero changes no float), and the
    first position whose sum reaches ``u·total`` carries probability. It costs ``K``
    comparisons a draw instead of ``S``.
    """
    P = mdp.transitions
    counts = np.diff(P.indptr)
    rows = np.repeat(np.arange(P.shape[0]), counts)
    position = np.arange(P.nnz) - P.indptr[rows]
    successors = np.zeros((P.shape[0], counts.max()), dtype=np.int64)
    probabilities = np.zeros(successors.shape)
    successors[rows, position] = P.indices
    probabilities[rows, position] = P.data
    return successors, np.cumsum(probabilities, axis=1), counts - 1


def _check_compatible(mdp: TabularMDP, traj: Trajectories) -> None:
    if traj.horizon != mdp.horizon:
        raise ValueError(f"trajectories: horizon {traj.horizon} does not match the MDP's horizon {mdp.horizon}")
    if traj.states.min(initial=0) < 0 or traj.states.max(initial=0) >= mdp.n_states:
        raise ValueError(f"trajectories: state ids must lie in [0, {mdp.n_states})")


def state_visits(mdp: TabularMDP, traj: Trajectories) -> sp.csr_matrix:
    """Discounted visit counts ``C[n, s] = Σ_{t<T} γ^t [s_t = s]`` as a sparse ``(N, S)`` matrix."""
    _check_compatible(mdp, traj)
    n, T = len(traj), mdp.horizon
    rows = np.repeat(np.arange(n), T)
    weights = np.tile(mdp.discounts, n)
    return sp.csr_matrix((weights, (rows, traj.states[:, :T].ravel())), shape=(n, mdp.n_states))


def feature_counts(mdp: TabularMDP, traj: Trajectories) -> np.ndarray:
    """Per-trajectory feature counts ``φ(τ) = Σ_{t<T} γ^t φ(s_t)``, shape ``(N, d)``."""
    return np.asarray(state_visits(mdp, traj) @ mdp.features)


def mean_feature_counts(mdp: TabularMDP, traj: Trajectories) -> np.ndarray:
    """Empirical feature expectation ``μ̂ = (1/N) Σ_n φ(τ_n)``, shape ``(d,)``."""
    return np.asarray(state_visits(mdp, traj).mean(axis=0)).ravel() @ mdp.features


def trajectory_returns(mdp: TabularMDP, traj: Trajectories, reward: np.ndarray | None = None) -> np.ndarray:
    """Per-trajectory returns ``Σ_{t<T} γ^t r(s_t)`` (true reward by default), shape ``(N,)``."""
    r = mdp.reward if reward is None else np.asarray(reward, dtype=float)
    return np.asarray(state_visits(mdp, traj) @ r).ravel()


#: Floor on action probabilities before taking logs (a deterministic policy gives 0).
PROB_FLOOR = 1e-12


def log_likelihoods(traj: Trajectories, policy: np.ndarray) -> np.ndarray:
    """``Σ_t log π_t(a_t | s_t)`` per trajectory (probabilities floored at :data:`PROB_FLOOR`), shape ``(N,)``."""
    T = traj.horizon
    if policy.shape[0] != T:
        raise ValueError(f"policy: horizon {policy.shape[0]} does not match the trajectories' {T}")
    probs = policy[np.arange(T)[None, :], traj.states[:, :T], traj.actions]
    return np.log(np.maximum(probs, PROB_FLOOR)).sum(axis=1)


def n_contaminated(n: int, delta: float) -> int:
    """Number of replaced demonstrations: ``⌊δ·N + ½⌋`` (round half up)."""
    if not 0.0 <= delta <= 1.0:
        raise ValueError(f"delta: the contamination ratio must lie in [0, 1], got {delta}")
    return int(np.floor(delta * n + 0.5))


def mix(
    expert: Trajectories, other: Trajectories, delta: float, rng: np.random.Generator
) -> tuple[Trajectories, np.ndarray]:
    """Replace a fraction ``δ`` of ``N = len(expert)`` expert demonstrations.

    Keeps ``N − k`` expert trajectories and takes ``k = ⌊δN + ½⌋`` from ``other``, each
    subset drawn without replacement from ``rng``.

    Returns:
        The ``N`` mixed trajectories (expert first) and a boolean mask marking the
        ones taken from ``other``.
    """
    n = len(expert)
    k = n_contaminated(n, delta)
    if k > len(other):
        raise ValueError(f"mix: delta={delta} needs {k} other trajectories, only {len(other)} given")
    if other.horizon != expert.horizon:
        raise ValueError(f"mix: horizons differ ({expert.horizon} vs {other.horizon})")
    keep = np.sort(rng.choice(n, size=n - k, replace=False))
    take = np.sort(rng.choice(len(other), size=k, replace=False))
    mixed = Trajectories.concatenate(expert[keep], other[take])
    return mixed, np.arange(n) >= n - k
