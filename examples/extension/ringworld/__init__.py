"""An example of advirl's extension points: a world and an attacker defined outside advirl.

Their config members live in ``ringworld/conf`` (``env/ring.yaml``, ``attacker/worst_mixture.yaml``),
which the package's Hydra plugin puts on Hydra's search path (``hydra_plugins/ringworld``):
once installed, ``python -m advirl env=ring attacker=worst_mixture trusted_packages=[ringworld]``
runs them. ``trusted_packages`` is what lets advirl instantiate code defined here.
"""

from __future__ import annotations

import numpy as np

from advirl.attackers.base import Attacker, parse_norm
from advirl.attackers.flow import policy_from_occupancy
from advirl.attackers.result import AttackResult, feature_distance, make_result
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, occupancy, policy_return, value_iteration


def ring(size: int = 8, horizon: int = 12, goal: int = 4, slip: float = 0.1) -> TabularMDP:
    """``size`` states on a circle; actions stay, step clockwise, step anticlockwise (with
    probability ``slip`` a step goes the other way). Reward +1 at ``goal``, −1 elsewhere;
    start at state 0; one-hot features."""
    if size < 3 or not 0 <= goal < size:
        raise ValueError(f"ring: size must be >= 3 and 0 <= goal < size, got size={size}, goal={goal}")
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"ring: slip must lie in [0, 1], got {slip}")
    states = np.arange(size)
    P = np.zeros((size, 3, size))
    P[states, 0, states] = 1.0
    for action, step in ((1, 1), (2, -1)):
        P[states, action, (states + step) % size] += 1.0 - slip
        P[states, action, (states - step) % size] += slip
    reward = np.full(size, -1.0)
    reward[goal] = 1.0
    p0 = np.eye(size)[0]
    return TabularMDP(P, p0, horizon, np.eye(size), reward, name=f"ring{size}")


class WorstMixtureAttacker(Attacker):
    """Walks from the expert's occupancy towards the worst policy's, as far as the budget allows.

    ``x(λ) = (1 − λ)·x_E + λ·x_W`` is an occupancy measure for every λ ∈ [0, 1] (the flow
    polytope is convex), its features move linearly in λ, and its true return falls
    linearly, so the largest λ with ``‖μ(x(λ)) − μ̂_E‖_p ≤ ε`` (bisection) is the attack. A
    weaker attack than the QCLP, which searches the whole feasible set, by construction.
    """

    name = "worst_mixture"

    def __init__(self, norm: float | str = 2, steps: int = 60):
        self.norm = parse_norm(norm)
        self.steps = steps

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        if expert_policy is None:
            raise ValueError("expert_policy: the worst_mixture attacker starts from the expert and needs its policy")
        worst = value_iteration(mdp, -(mdp.features @ mdp.reward_weights)).policy
        x_expert, x_worst = occupancy(mdp, expert_policy)[1], occupancy(mdp, worst)[1]

        def distance(lam: float) -> float:
            policy = policy_from_occupancy((1 - lam) * x_expert + lam * x_worst)
            return feature_distance(feature_expectation(mdp, policy), mu_expert, self.norm)

        if distance(0.0) > epsilon:
            raise ValueError(
                f"epsilon={epsilon:g}: the expert's own features are {distance(0.0):.4g} away; use a larger epsilon"
            )
        low, high = 0.0, 1.0
        if distance(1.0) <= epsilon:
            low = 1.0
        for _ in range(self.steps if low < 1.0 else 0):
            mid = (low + high) / 2
            low, high = (mid, high) if distance(mid) <= epsilon else (low, mid)
        policy = policy_from_occupancy((1 - low) * x_expert + low * x_worst)
        return make_result(
            attacker=self.name,
            mdp=mdp,
            policy=policy,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status=f"lambda={low:.6f}",
            objective=policy_return(mdp, policy),
            solve_time=0.0,
        )
