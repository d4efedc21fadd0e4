"""No attack: the "adversary" is the expert itself, for δ = 0 and for controls."""

from __future__ import annotations

import numpy as np

from advirl.attackers.base import Attacker, parse_norm
from advirl.attackers.result import AttackResult, make_result
from advirl.mdp import TabularMDP
from advirl.planning import policy_return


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
            attacker=self.name,
            mdp=mdp,
            policy=expert_policy,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status="expert",
            objective=policy_return(mdp, expert_policy),
            solve_time=0.0,
        )
