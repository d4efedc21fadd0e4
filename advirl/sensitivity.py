"""Derivatives of soft planning: what a learner-aware adversary differentiates.

Two quantities, both exact and vectorised over states and actions (loops run over time):

* :func:`feature_jacobian`, ``H = ∂μ(ŵ)/∂ŵ`` of the MaxEnt model at temperature 1, by
  forward-mode differentiation of soft value iteration and of the occupancy pass. With
  ``r̂ = φŵ`` and a tangent ``u`` (``dr̂ = φu``), backwards in time

      dQ_t = dr̂ + γ P dV_{t+1},   dV_t = Σ_a π_t dQ_t,   d log π_t = dQ_t − dV_t,

  then forwards ``dD_0 = 0``, ``dD_{t+1} = Pᵀ(π_t dD_t + π_t D_t d log π_t)`` and
  ``Hu = Σ_t γ^t φᵀ dD_t``. ``μ(ŵ)`` is the gradient of ``log Z(ŵ) = Σ_s p0(s) V_0(s)``,
  the soft optimal value, which is convex in ``ŵ`` (a maximum over policies of the return
  plus the causal entropy, each affine in ``ŵ``). So ``H = ∇² log Z`` is symmetric and
  positive semi-definite for any dynamics and any ``γ``, singular along the directions
  that leave the policy alone (with one-hot features, adding a constant to every weight).
  In general ``H = Cov(Φ, G)``, the covariance under the soft policy of the discounted
  feature counts ``Φ = Σ_t γ^t φ(s_t, a_t)`` with the policy's score
  ``G = Σ_t ∇_ŵ log π_t(a_t|s_t)``. With ``γ = 1`` it is the Fisher information
  ``E[G Gᵀ]`` of the causal-entropy model, as the dynamics' noise is uncorrelated with
  the score. Only with deterministic dynamics (and ``γ = 1``) is it also the covariance of
  the feature counts, given the start state: then ``G = Φ − E[Φ | s_0]``.

* :func:`return_gradient`, ``∇_r̂ J`` of the true return ``J(π^β(r̂))`` of the soft
  policy of ``r̂`` at temperature ``β``. The policy-gradient identity gives
  ``dJ = Σ_t Σ_{s,a} c_t(s,a) dQ_t(s,a)`` with ``c_t = γ^t D_t π_t A_t / β``, where ``A_t``
  is the advantage of the *true* reward under ``π^β``. Pushing the coefficients of
  ``dV_{t+1}`` forward, ``h_0 = 0`` and ``h_{t+1} = γ Pᵀ(c_t + h_t π_t)``, gives
  ``∇_r̂ J(s) = Σ_t Σ_a (c_t(s,a) + h_t(s) π_t(a|s))``: one backward and one forward pass.

Layouts follow :mod:`advirl.planning`: policies action-major ``(T, A, S, K)`` inside.
"""

from __future__ import annotations

import numpy as np

from advirl.mdp import TabularMDP
from advirl.planning import _soft_backward_induction, _state_occupancy

#: Tangents pushed through soft value iteration at once (memory: ``T·A·S`` floats each).
CHUNK = 64


def feature_jacobian(mdp: TabularMDP, weights: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
    """``H[:, columns]`` with ``H = ∂μ(ŵ)/∂ŵ``, the ``(d, len(columns))`` Jacobian of the
    feature expectation of the soft (temperature 1) policy of ``r̂ = φŵ`` (all columns by default)."""
    w = np.asarray(weights, dtype=float)
    if w.shape != (mdp.n_features,):
        raise ValueError(f"weights: expected shape ({mdp.n_features},), got {w.shape}")
    columns = np.arange(mdp.n_features) if columns is None else np.asarray(columns, dtype=int)
    reward = mdp.features @ w
    pi = _soft_backward_induction(mdp, reward[None, :, None], 1.0, mdp.discount).policy  # (T, A, S, 1)
    D = _state_occupancy(mdp, pi)  # (T, S, 1)
    blocks = [_tangents(mdp, pi, D, mdp.features[:, columns[i : i + CHUNK]]) for i in range(0, len(columns), CHUNK)]
    return np.concatenate(blocks, axis=1) if blocks else np.zeros((mdp.n_features, 0))


def _tangents(mdp: TabularMDP, pi: np.ndarray, D: np.ndarray, d_reward: np.ndarray) -> np.ndarray:
    """``dμ`` ``(d, K)`` for the reward tangents ``d_reward`` ``(S, K)`` at the soft policy ``pi``."""
    T, A, S, _ = pi.shape
    K = d_reward.shape[1]
    d_value = np.zeros((S, K))
    d_log_pi = np.empty((T, A, S, K))
    for t in range(T - 1, -1, -1):
        d_q = d_reward[None] + mdp.discount * (mdp.transitions_by_action @ d_value).reshape(A, S, K)
        d_value = (pi[t] * d_q).sum(axis=0)
        d_log_pi[t] = d_q - d_value[None]
    d_visits = np.zeros((S, K))
    d_state = np.zeros((S, K))
    for t, weight in enumerate(mdp.discounts):
        d_visits += weight * d_state
        if t + 1 < T:
            d_x = pi[t] * (d_state[None] + D[t][None] * d_log_pi[t])
            d_state = mdp.inflow_by_action @ d_x.reshape(A * S, K)
    return mdp.features_t_sparse @ d_visits


def return_gradient(mdp: TabularMDP, reward: np.ndarray, temperature: float) -> tuple[float, np.ndarray]:
    """``(J, ∇_r̂ J)``: the true return of the soft policy of the state reward ``reward`` at
    ``temperature`` ``β > 0``, and its gradient with respect to that reward ``(S,)``."""
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    r_hat = np.asarray(reward, dtype=float)
    if r_hat.shape != (S,):
        raise ValueError(f"reward: expected shape ({S},), got {r_hat.shape}")
    pi = _soft_backward_induction(mdp, r_hat[None, :, None], temperature, mdp.discount).policy[..., 0]  # (T, A, S)
    D = _state_occupancy(mdp, pi[..., None])[..., 0]  # (T, S)
    true = mdp.reward
    value = np.zeros(S)
    advantage = np.empty((T, A, S))
    for t in range(T - 1, -1, -1):  # policy evaluation of the true reward
        q = true[None] + mdp.discount * (mdp.transitions_by_action @ value).reshape(A, S)
        value = (pi[t] * q).sum(axis=0)
        advantage[t] = q - value[None]
    ret = float(mdp.initial @ value)
    gradient = np.zeros(S)
    carried = np.zeros(S)  # h_t, the coefficient of dV_t
    for t, weight in enumerate(mdp.discounts):
        coefficient = weight * D[t][None] * pi[t] * advantage[t] / temperature + carried[None] * pi[t]
        gradient += coefficient.sum(axis=0)
        carried = mdp.discount * (mdp.inflow_by_action @ coefficient.reshape(A * S))
    return ret, gradient
