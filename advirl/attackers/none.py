"""No attack: the "adversary" is the expert itself, for δ = 0 and for controls."""

from __future__ import annotations

import numpy as np

from advirl.attackers.base import Attacker, AttackResult, make_result, parse_norm
from advirl.mdp import TabularMDP
from advirl.planning import occupancy, policy_return


class NoAttacker(Attacker):
    """Returns the expert's own policy; ``ε`` is recorded but does not constrain anything.

    What it knows: the expert's policy, and nothing else.
    """

    name = "none"

    def __init__(self, norm: float | str = 2):
        self.norm = parse_norm(norm)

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
            raise ValueError("expert_policy: the 'none' attacker replays the expert and needs its policy")
        return make_result(
            self.name,
            mdp,
            expert_policy,
            occupancy(mdp, expert_policy)[1],
            mu_expert,
            epsilon,
            self.norm,
            "expert",
            policy_return(mdp, expert_policy),
            0.0,
        )
