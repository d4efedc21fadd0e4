"""Finite-horizon planning on a :class:`~advirl.mdp.TabularMDP`.

All functions work on time-indexed policies ``π`` of shape ``(T, S, A)`` with
``π[t, s, a] = π_t(a | s)``, and on state rewards ``r`` of shape ``(S,)``. The horizon
convention is the one of :mod:`advirl.mdp`: ``V_T = 0`` and

    Q_t(s, a) = r(s) + γ Σ_s' P(s' | s, a) V_{t+1}(s'),   t = T-1, …, 0.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from advirl.mdp import TabularMDP

#: Two Q-values closer than this (relative to their scale) count as a tie.
TIE_RTOL = 1e-10


class Plan(NamedTuple):
    """A time-indexed policy ``(T, S, A)`` and its values ``V`` of shape ``(T+1, S)``."""

    policy: np.ndarray
    values: np.ndarray


def _reward(mdp: TabularMDP, reward: np.ndarray | None) -> np.ndarray:
    r = mdp.reward if reward is None else np.asarray(reward, dtype=float)
    if r.shape != (mdp.n_states,):
        raise ValueError(f"reward: expected shape ({mdp.n_states},), got {r.shape}")
    return r


Backup = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _backward_induction(mdp: TabularMDP, rewards: np.ndarray, backup: Backup, discount: float) -> Plan:
    """Backward induction on a batch of ``K`` rewards at once.

    ``V_T = 0``, then ``(V_t, π_t) = backup(Q_t)`` for ``t = T-1, …, 0``, where
    ``Q_t(s, a) = r_t(s) + discount · Σ_s' P(s'|s,a) V_{t+1}(s')``. ``rewards`` is
    ``(1, S, K)`` (the same every step) or ``(T, S, K)``.

    Internal layout: ``V`` is ``(T+1, S, K)`` and ``π`` is ``(T, A, S, K)``, action-major,
    so that the reductions over actions run over the first axis, and a batch of ``K``
    costs little more than one (numpy's per-call overhead dominates at these sizes).
    Every operation is elementwise, a reduction over actions or a sparse product, whose
    order of summation does not depend on ``K``: a column of a batch is bit for bit the
    answer for that reward alone.
    """
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    K = rewards.shape[-1]
    per_step = np.broadcast_to(rewards, (T, S, K))
    values = np.zeros((T + 1, S, K))
    policy = np.empty((T, A, S, K))
    for t in range(T - 1, -1, -1):
        expected = (mdp.transitions_by_action @ values[t + 1]).reshape(A, S, K)
        values[t], policy[t] = backup(per_step[t] + discount * expected)
    return Plan(policy, values)


def _unbatched(plan: Plan) -> Plan:
    """A batch of one in the public layout: ``π`` of shape ``(T, S, A)``, ``V`` of ``(T+1, S)``."""
    return Plan(np.ascontiguousarray(plan.policy[..., 0].transpose(0, 2, 1)), plan.values[..., 0])


def _batch_of_one(reward: np.ndarray) -> np.ndarray:
    """A state reward ``(S,)``, or per step ``(T, S)``, as a batch of one ``(…, S, 1)``."""
    return reward[..., None] if reward.ndim == 2 else reward[None, :, None]


def value_iteration(mdp: TabularMDP, reward: np.ndarray | None = None) -> Plan:
    """Optimal finite-horizon planning: ``V_t = max_a Q_t``.

    The policy is deterministic, one-hot over actions; ties (within ``TIE_RTOL``)
    go to the lowest action index. ``reward`` defaults to the true reward.
    """

    def greedy(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # q: (A, S, K)
        best = q.max(axis=0, keepdims=True)
        action = np.argmax(q >= best - TIE_RTOL * np.maximum(1.0, np.abs(best)), axis=0)
        return np.take_along_axis(q, action[None], axis=0)[0], np.arange(q.shape[0])[:, None, None] == action

    return _unbatched(_backward_induction(mdp, _batch_of_one(_reward(mdp, reward)), greedy, mdp.discount))


def optimal_q_values(mdp: TabularMDP, rewards: np.ndarray) -> np.ndarray:
    """``Q*_t(s, a)`` of a batch of state rewards ``(S, K)``, shape ``(T, A, S, K)``
    (action-major, as :func:`_backward_induction` keeps policies)."""
    return _q_values(mdp, rewards, lambda q: q.max(axis=0))


def soft_q_values(mdp: TabularMDP, rewards: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """The soft ``Q_t(s, a)`` at temperature ``α`` (:func:`soft_value_iteration`'s) of a batch of
    state rewards ``(S, K)``, shape ``(T, A, S, K)``, as :func:`optimal_q_values` gives ``Q*``."""
    soft = _soft_backup(alpha)
    return _q_values(mdp, rewards, lambda q: soft(q.copy())[0])  # the backup works in place


def _q_values(mdp: TabularMDP, rewards: np.ndarray, value: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``Q_t`` of every step, with ``V_t = value(Q_t)`` (``Q_t`` of shape ``(A, S, K)``)."""

    def keep_q(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # the "policy" slot stores Q itself
        return value(q), q

    return _backward_induction(mdp, np.asarray(rewards, dtype=float)[None], keep_q, mdp.discount).policy


def soft_value_iteration(mdp: TabularMDP, reward: np.ndarray | None = None, alpha: float = 1.0) -> Plan:
    """Soft (maximum causal entropy) planning at temperature ``α > 0``.

    ``V_t = α logsumexp(Q_t / α)`` and ``π_t(a|s) = exp((Q_t(s,a) − V_t(s)) / α)``.
    As ``α → 0`` this tends to :func:`value_iteration`. ``Σ_s p0(s) V_0(s)`` is the
    log-partition function ``log Z`` of MaxEnt IRL when ``α = 1``.
    """
    return _unbatched(_soft_backward_induction(mdp, _batch_of_one(_reward(mdp, reward)), alpha, mdp.discount))


def _soft_backup(alpha: float) -> Backup:
    """``(V, π)`` from ``Q`` of shape ``(A, S, K)`` at temperature ``α``."""
    if not alpha > 0:
        raise ValueError(f"alpha: the soft temperature must be > 0, got {alpha}")

    def soft(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # A stable logsumexp that reuses its exponentials for the policy, in place: every
        # caller hands over a fresh q (dividing by α = 1 is exact, so it is skipped).
        q_max = q.max(axis=0, keepdims=True)
        np.subtract(q, q_max, out=q)
        if alpha != 1.0:
            np.divide(q, alpha, out=q)
        np.exp(q, out=q)
        total = q.sum(axis=0, keepdims=True)
        return (q_max + alpha * np.log(total))[0], np.divide(q, total, out=q)

    return soft


def _soft_backward_induction(mdp: TabularMDP, rewards: np.ndarray, alpha: float, discount: float) -> Plan:
    return _backward_induction(mdp, rewards, _soft_backup(alpha), discount)


def check_policy(mdp: TabularMDP, policy: np.ndarray, name: str = "policy") -> np.ndarray:
    """Validate a time-indexed policy: shape ``(T, S, A)``, finite, rows summing to one."""
    pi = np.asarray(policy, dtype=float)
    expected = (mdp.horizon, mdp.n_states, mdp.n_actions)
    if pi.shape != expected:
        raise ValueError(f"{name}: expected shape {expected}, got {pi.shape}")
    if not np.all(np.isfinite(pi)) or np.any(pi < 0):
        t, s, a = np.argwhere(~(pi >= 0) | ~np.isfinite(pi))[0]
        raise ValueError(f"{name}: negative or non-finite probability at (t, s, a)=({t}, {s}, {a})")
    err = np.abs(pi.sum(axis=2) - 1.0)
    if np.any(err > 1e-6):
        t, s = np.argwhere(err > 1e-6)[0]
        raise ValueError(f"{name}: row (t={t}, s={s}) sums to {pi[t, s].sum():.10g}, not 1")
    return pi


def _state_occupancy(mdp: TabularMDP, pi: np.ndarray) -> np.ndarray:
    """``D`` of shape ``(T, S, K)`` for a batch of policies ``(T, A, S, K)`` (internal layout)
    already known to be valid: ``D_{t+1} = Pᵀ x_t`` with ``x_t = D_t π_t``."""
    T, A, S, K = pi.shape
    D = np.empty((T, S, K))
    D[0] = mdp.initial[:, None]
    for t in range(T - 1):
        D[t + 1] = mdp.inflow_by_action @ (D[t] * pi[t]).reshape(A * S, K)
    return D


def _batched_policy(pi: np.ndarray) -> np.ndarray:
    """A public ``(T, S, A)`` policy as a batch of one, ``(T, A, S, 1)``."""
    return pi.transpose(0, 2, 1)[..., None]


def _discounted_visits(mdp: TabularMDP, D: np.ndarray) -> np.ndarray:
    """``Σ_t γ^t D_t``, shape ``(S, K)``; a sum in ``t`` order, the same for any ``K``."""
    visits = np.zeros(D.shape[1:])
    for t, weight in enumerate(mdp.discounts):
        visits += weight * D[t]
    return visits


def occupancy(mdp: TabularMDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """State and state-action occupancies of a time-indexed policy.

    ``D_0 = p0``, ``x_t(s,a) = D_t(s) π_t(a|s)``, ``D_{t+1}(s') = Σ_{s,a} x_t(s,a) P(s'|s,a)``.

    Returns:
        ``D`` of shape ``(T, S)`` and ``x`` of shape ``(T, S, A)``; each ``D_t`` sums to one.
    """
    pi = check_policy(mdp, policy)
    D = _state_occupancy(mdp, _batched_policy(pi))[..., 0]
    return D, D[:, :, None] * pi


def causal_entropy(mdp: TabularMDP, policy: np.ndarray) -> float:
    """The undiscounted causal entropy ``H = −Σ_t Σ_{s,a} x_t(s,a) log π_t(a|s)`` of a policy."""
    _, x = occupancy(mdp, policy)
    pi = np.asarray(policy, dtype=float)
    return float(-np.sum(x * np.log(np.where(x > 0, pi, 1.0))))


def expected_visits(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """Expected visits ``Σ_t D_t(s)`` of each state, undiscounted (a count of steps), shape ``(S,)``."""
    return _state_occupancy(mdp, _batched_policy(check_policy(mdp, policy)))[..., 0].sum(axis=0)


def features_of_visits(mdp: TabularMDP, D: np.ndarray) -> np.ndarray:
    """``μ`` of shape ``(d, K)`` from ``D`` of shape ``(T, S, K)``."""
    return mdp.features_t_sparse @ _discounted_visits(mdp, D)


def feature_expectation(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """``μ(π) = Σ_t γ^t Σ_s D_t(s) φ(s)``, shape ``(d,)``."""
    return features_of_visits(mdp, _state_occupancy(mdp, _batched_policy(check_policy(mdp, policy))))[:, 0]


def policy_return(mdp: TabularMDP, policy: np.ndarray, reward: np.ndarray | None = None) -> float:
    """Exact expected return ``E[Σ_t γ^t r(s_t)]`` of ``policy`` (true reward by default)."""
    r = _reward(mdp, reward)
    D = _state_occupancy(mdp, _batched_policy(check_policy(mdp, policy)))
    return float(r @ _discounted_visits(mdp, D)[:, 0])


def uniform_policy(mdp: TabularMDP) -> np.ndarray:
    """The uniformly random policy, shape ``(T, S, A)``."""
    return np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)


@dataclass(frozen=True)
class SoftModel:
    """Soft planning's answer: ``p0·V_0``, the feature expectation and the policy.

    ``log_partition`` is ``log Z`` at temperature 1 and ``τ log Z`` at temperature ``τ``.
    """

    log_partition: float
    features: np.ndarray
    policy: np.ndarray


@dataclass(frozen=True)
class SoftModels:
    """:class:`SoftModel` for a batch of ``K`` rewards: ``log_partition`` ``(K,)``,
    ``features`` ``(K, d)``; ``model(k)`` is the ``k``-th in full."""

    log_partition: np.ndarray
    features: np.ndarray
    policies: np.ndarray  # (T, A, S, K), the internal layout of _backward_induction

    def model(self, k: int) -> SoftModel:
        policy = np.ascontiguousarray(self.policies[..., k].transpose(0, 2, 1))
        return SoftModel(float(self.log_partition[k]), self.features[k], policy)


def _models(mdp: TabularMDP, plan: Plan) -> SoftModels:
    # The soft policy is normalised by construction: skip the validation on this hot path
    # (the learner checks its final policy, which is where divergence would show).
    features = features_of_visits(mdp, _state_occupancy(mdp, plan.policy))
    return SoftModels((mdp.initial_sparse @ plan.values[0])[0], np.ascontiguousarray(features.T), plan.policy)


def _state_rewards(mdp: TabularMDP, weights: np.ndarray) -> np.ndarray:
    """``r̂ = φŵ`` for a batch of weights ``(K, d)``, as ``(1, S, K)`` rewards."""
    weights = np.asarray(weights, dtype=float)
    if weights.ndim != 2 or weights.shape[1] != mdp.n_features:
        raise ValueError(f"weights: expected shape (K, {mdp.n_features}), got {weights.shape}")
    return (mdp.features_t_sparse.T @ weights.T)[None]


def soft_models(mdp: TabularMDP, weights: np.ndarray) -> SoftModels:
    """:func:`soft_model` for a batch of weights ``(K, d)`` at once, column ``k`` bit for bit
    equal to ``soft_model(mdp, weights[k])``; ``K`` of them cost far less than ``K`` calls."""
    return _models(mdp, _soft_backward_induction(mdp, _state_rewards(mdp, weights), 1.0, mdp.discount))


@dataclass(frozen=True)
class _Reachable:
    """The soft planner's matrices restricted to the reachable ``(t, s)``.

    Attributes:
        states: per ``t``, the states that can be occupied at ``t``.
        backward: per ``t``, the rows ``(a, s)`` of :attr:`~advirl.mdp.TabularMDP.transitions_by_action`
            for ``s`` in ``states[t]``, action-major.
        forward: per ``t < T−1``, the inflow into ``states[t+1]`` from those ``(a, s)``.
    """

    states: list[np.ndarray]
    backward: list[sp.csr_matrix]
    forward: list[sp.csr_matrix]


_REACHABLE: weakref.WeakKeyDictionary[TabularMDP, _Reachable] = weakref.WeakKeyDictionary()


def _reachable(mdp: TabularMDP) -> _Reachable:
    found = _REACHABLE.get(mdp)
    if found is None:
        S, A = mdp.n_states, mdp.n_actions
        states = [np.flatnonzero(row) for row in mdp.reachable()]
        rows = [(np.arange(A)[:, None] * S + s[None]).ravel() for s in states]  # (a, s) action-major
        backward = [mdp.transitions_by_action[r] for r in rows]
        forward = [mdp.inflow_by_action[states[t + 1]][:, rows[t]].tocsr() for t in range(mdp.horizon - 1)]
        found = _REACHABLE[mdp] = _Reachable(states, backward, forward)
    return found


def soft_partitions(mdp: TabularMDP, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log Z`` ``(K,)`` and ``μ`` ``(K, d)`` of :func:`soft_models`, bit for bit, computed on
    the reachable ``(t, s)`` only: the learner's objective, which needs nothing else."""
    return _reachable_partitions(mdp, _state_rewards(mdp, weights), 1.0, mdp.discount)


def _reachable_partitions(
    mdp: TabularMDP, rewards: np.ndarray, temperature: float, discount: float
) -> tuple[np.ndarray, np.ndarray]:
    """``p0·V_0`` and ``μ`` of :func:`_soft_backward_induction` on ``rewards`` (``(1, S, K)``
    or ``(T, S, K)``), bit for bit, on the reachable ``(t, s)`` only.

    A state that cannot be occupied at ``t`` feeds no reachable state's value at ``t − 1``
    and carries no mass, so leaving it out changes no reachable value, and the forward
    sums only skip terms that are exactly zero.
    """
    reach = _reachable(mdp)
    backup = _soft_backup(temperature)
    T, S, A, K = mdp.horizon, mdp.n_states, mdp.n_actions, rewards.shape[-1]
    per_step = np.broadcast_to(rewards, (T, S, K))
    values = np.zeros((S, K))
    policies = []
    for t in range(T - 1, -1, -1):
        s = reach.states[t]
        v, pi = backup(per_step[t][s] + discount * (reach.backward[t] @ values).reshape(A, len(s), K))
        values = np.zeros((S, K))
        values[s] = v
        policies.append(pi)
    policies.reverse()
    D = np.zeros((T, S, K))
    mass = mdp.initial[reach.states[0], None] * np.ones((1, K))
    for t in range(T):
        D[t, reach.states[t]] = mass
        if t < T - 1:
            mass = reach.forward[t] @ (mass * policies[t]).reshape(-1, K)
    return (mdp.initial_sparse @ values)[0], np.ascontiguousarray(features_of_visits(mdp, D).T)


def entropy_regularised_partition(
    mdp: TabularMDP, state_reward: np.ndarray, temperature: float = 1.0
) -> tuple[float, np.ndarray]:
    """The optimal value and the maximiser's features of :func:`entropy_regularised_model`,
    bit for bit, without the policy (on the reachable ``(t, s)`` only)."""
    value, features = _reachable_partitions(mdp, _discounted_rewards(mdp, state_reward), temperature, 1.0)
    return float(value[0]), features[0]


def _discounted_rewards(mdp: TabularMDP, state_reward: np.ndarray) -> np.ndarray:
    """The time-indexed reward ``γ^t r(s)`` as a batch of one, ``(T, S, 1)``, for an undiscounted backup."""
    reward = _reward(mdp, state_reward)
    return _batch_of_one(mdp.discounts[:, None] * reward[None])


def soft_model(mdp: TabularMDP, weights: np.ndarray, *, discount_entropy: bool = True) -> SoftModel:
    """``log Z(ŵ) = p0·V_0`` and ``μ(ŵ) = ∂ log Z / ∂ŵ`` under soft planning at α = 1 on ``r̂ = φŵ``.

    By duality ``log Z(ŵ) = max_π E_π[Σ_t γ^t r̂(s_t)] + H(π)``, attained by the returned
    soft policy, with ``μ(ŵ)`` its (discounted) feature expectation. The entropy term is

    * ``discount_entropy=True`` (soft value iteration with the MDP's γ, the MaxEnt IRL
      learner's model): the discounted causal entropy ``Σ_t γ^t E[−log π_t(a_t|s_t)]``;
    * ``discount_entropy=False``: the undiscounted causal entropy
      ``Σ_t E[−log π_t(a_t|s_t)]`` (:func:`entropy_regularised_model` at τ = 1, the
      max-entropy baseline's program). Both agree when ``γ = 1``.
    """
    if not discount_entropy:
        return entropy_regularised_model(mdp, mdp.features @ weights)
    return soft_models(mdp, np.asarray(weights, dtype=float)[None]).model(0)


def entropy_regularised_model(mdp: TabularMDP, state_reward: np.ndarray, temperature: float = 1.0) -> SoftModel:
    """``max_π E_π[Σ_t γ^t r(s_t)] + τ·H(π)`` with ``H(π) = Σ_t E[−log π_t(a_t|s_t)]`` the
    undiscounted causal entropy, solved by an undiscounted soft backup of the time-indexed
    reward ``γ^t r(s)`` at temperature ``τ``.

    Returns the optimal value (``log_partition``), the maximiser's discounted feature
    expectation and the maximiser ``π_t(a|s) ∝ exp(Q_t(s,a)/τ)``.
    """
    rewards = _discounted_rewards(mdp, state_reward)
    return _models(mdp, _soft_backward_induction(mdp, rewards, temperature, 1.0)).model(0)
