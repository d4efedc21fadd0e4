"""Entropy-regularised occupancy programs, solved through their Lagrange dual by soft DP.

The program, over occupancies ``x`` of the flow polytope (see :mod:`advirl.attackers.flow`),

    maximise_x   Σ_t γ^t Σ_{s,a} x_t(s,a) q(s)  +  τ·H(x)
    subject to   ‖F x − μ̂_E‖_2 ≤ ε,

where ``q`` is a state objective, ``τ > 0`` a temperature and ``H`` the undiscounted
causal entropy ``−Σ_t Σ_{s,a} x_t(s,a) log(x_t(s,a) / Σ_a' x_t(s,a'))``. The max-entropy
random baseline is ``q = 0, τ = 1``; the entropy-regularised attacker is ``q = −r`` (it
maximises ``−return + τ·H``).

Its Lagrange dual, with ``V_τ(z) = max_x Σ_t γ^t x_t·(q + φz) + τ·H(x)`` given by an
undiscounted soft backup at temperature ``τ``
(:func:`~advirl.planning.entropy_regularised_model`), is

    minimise_z   h(z) = V_τ(z) − zᵀμ̂_E + ε‖z‖_2,      ∇h(z) = μ(z) − μ̂_E + ε z/‖z‖_2,

with ``μ(z)`` the feature expectation of the soft policy of ``q + φz``. For ``ε > ε_min``
(Slater) ``min h`` is the program's optimum and the soft policy at ``z*`` its maximiser.
Every ``h(z)`` bounds the optimum from above, and the optimum is at least
``min_x Σ γ^t x·q`` (``H ≥ 0``), so ``h(z)`` below that bound certifies that the ball
misses the polytope.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from advirl.mdp import TabularMDP
from advirl.planning import (
    SoftModel,
    entropy_regularised_model,
    entropy_regularised_partition,
    policy_return,
    value_iteration,
)

#: A dual value below the program's lower bound by more than this (relative) certifies infeasibility.
INFEASIBLE_CERTIFICATE = 1e-8
#: The dual's gradient (a feature mismatch) must end below this, or the asked ``gtol`` if
#: looser, in every coordinate.
GRADIENT_TOL = 1e-5


class InfeasibleCertificate(Exception):
    """The dual went below the program's lower bound: no occupancy lies within ``ε``."""


class DualNotConverged(Exception):
    """L-BFGS stopped with a gradient above :data:`GRADIENT_TOL`."""


@dataclass(frozen=True)
class DualSolution:
    """The maximiser of the program, its entropy and the dual variable.

    Attributes:
        model: the soft model at ``z*``: its policy maximises the program.
        entropy: the policy's causal entropy ``H``.
        objective_return: ``Σ γ^t x·q`` of the policy.
        z: the dual variable ``z*``.
    """

    model: SoftModel
    entropy: float
    objective_return: float
    z: np.ndarray


def solve_entropy_dual(
    mdp: TabularMDP, mu_expert: np.ndarray, epsilon: float, objective: np.ndarray, temperature: float, gtol: float
) -> DualSolution:
    """Minimise ``h`` (module docstring) by L-BFGS from the direction that pulls the
    unconstrained maximiser's features towards ``μ̂_E``.

    Raises:
        InfeasibleCertificate: a dual value certified ``ε < ε_min``.
        DualNotConverged: the gradient did not reach :data:`GRADIENT_TOL` (or ``gtol``), or ``ε = 0``
            with the unconstrained maximiser outside the ball (the dual is then not smooth).
    """
    q = np.asarray(objective, dtype=float)
    mdp = mdp.without_reward()

    def model_at(z: np.ndarray) -> SoftModel:
        return entropy_regularised_model(mdp, q + mdp.features @ z, temperature)

    def solution(z: np.ndarray, model: SoftModel) -> DualSolution:
        q_return = policy_return(mdp, model.policy, q)
        entropy = (model.log_partition - z @ model.features - q_return) / temperature
        return DualSolution(model, float(entropy), q_return, z)

    zero = np.zeros(mdp.n_features)
    free = model_at(zero)
    if np.linalg.norm(free.features - mu_expert) <= epsilon:
        return solution(zero, free)
    lower = -policy_return(mdp, value_iteration(mdp, -q).policy, -q)  # min_x Σ γ^t x·q
    threshold = lower - INFEASIBLE_CERTIFICATE * max(1.0, abs(lower))

    def dual(z: np.ndarray) -> tuple[float, np.ndarray]:
        log_partition, features = entropy_regularised_partition(mdp, q + mdp.features @ z, temperature)
        norm = np.linalg.norm(z)
        value = log_partition - z @ mu_expert + epsilon * norm
        if value < threshold:
            raise InfeasibleCertificate
        return value, features - mu_expert + (epsilon * z / norm if norm > 0 else 0.0)

    if epsilon == 0:
        raise DualNotConverged("the dual needs epsilon > 0")
    start = mu_expert - free.features
    res = minimize(
        dual,
        start / np.linalg.norm(start),
        jac=True,
        method="L-BFGS-B",
        options=dict(maxiter=20000, maxfun=40000, ftol=0.0, gtol=gtol),
    )
    if not np.all(np.isfinite(res.x)) or np.abs(res.jac).max() > max(gtol, GRADIENT_TOL):
        raise DualNotConverged(f"L-BFGS stopped with gradient {np.abs(res.jac).max():.2e}: {res.message}")
    return solution(res.x, model_at(res.x))
