"""IRL learners: each maps demonstrations (their feature expectation, and for some the
trajectories) and the dynamics to a reward; :mod:`advirl.learners.base` says what they hand back."""

from advirl.learners.base import Learner, LearnerResult, PrefittedLearner
from advirl.learners.bayesian import BayesianIRL
from advirl.learners.maxent import MaxEntIRL
from advirl.learners.projection import ProjectionIRL
from advirl.learners.robust import RobustMaxEntIRL

__all__ = [
    "BayesianIRL",
    "Learner",
    "LearnerResult",
    "MaxEntIRL",
    "PrefittedLearner",
    "ProjectionIRL",
    "RobustMaxEntIRL",
]
