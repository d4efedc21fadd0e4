"""IRL learners: each maps demonstrations' feature expectations and dynamics to a reward."""

from advirl.learners.maxent import LearnerResult, MaxEntIRL, PrefittedIRL

__all__ = ["LearnerResult", "MaxEntIRL", "PrefittedIRL"]
