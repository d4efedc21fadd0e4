"""Attackers: each maps the expert's empirical features and a budget ε to a demonstrator policy."""

from advirl.attackers.base import Attacker
from advirl.attackers.learner_aware import LearnerAwareAttacker
from advirl.attackers.none import NoAttacker
from advirl.attackers.qclp import QCLPAttacker, SplitAttacker
from advirl.attackers.random import RandomAttacker
from advirl.attackers.result import AttackResult, Victim, make_result

__all__ = [
    "AttackResult",
    "Attacker",
    "LearnerAwareAttacker",
    "NoAttacker",
    "QCLPAttacker",
    "RandomAttacker",
    "SplitAttacker",
    "Victim",
    "make_result",
]
