"""Every learner member through a whole point: what it deploys, what it logs, and the
defences that do not apply to it."""

import numpy as np
import pytest

from advirl.attackers import QCLPAttacker
from advirl.data import mean_feature_counts
from advirl.defences import NoDefence, Partition, SpectralFilter, TrimmedMean
from advirl.envs import cliffworld
from advirl.errors import LearnerInputError
from advirl.evaluation import Evaluator, deploy
from advirl.experiment import run_point
from advirl.learners import BayesianIRL, MaxEntIRL, ProjectionIRL, RobustMaxEntIRL
from advirl.planning import feature_expectation, policy_return

LEARNERS = {
    "maxent": MaxEntIRL(),
    "robust_maxent": RobustMaxEntIRL(radius=0.5),
    "bayesian": BayesianIRL(samples=100, warmup=100),
    "projection": ProjectionIRL(tol=0.3),
}


def point(learner, defence=None):
    return run_point(
        cliffworld(),
        QCLPAttacker(),
        learner,
        Evaluator(n_eval=10),
        delta=0.2,
        epsilon=2.0,
        n_demos=60,
        seed=1,
        defence=defence,
    )


@pytest.mark.parametrize("name", LEARNERS)
def test_each_learner_scores_what_it_deploys_and_what_it_relearns(name):
    learner = LEARNERS[name]
    result = point(learner)
    mdp, metrics, learned = result.mdp, result.metrics, result.learned
    own = learned.deployed
    expected = own if own is not None else deploy(mdp, learned.reward)
    np.testing.assert_array_equal(result.deployed_policy, expected)
    assert metrics["return_deployed"] == pytest.approx(policy_return(mdp, expected), abs=1e-12)
    assert metrics["return_relearned"] == pytest.approx(policy_return(mdp, learned.policy), abs=1e-12)
    for key, value in learned.metrics.items():
        assert metrics[f"learner_{key}"] == value
    for key, policy in learned.also.items():
        assert metrics[f"return_{key}"] == pytest.approx(policy_return(mdp, policy), abs=1e-12)
    if name == "bayesian":
        assert 0 <= metrics["learner_acceptance"] <= 1 and metrics["learner_rhat"] > 0.9 and metrics["learner_ess"] > 0
    if name == "projection":
        assert metrics["learner_distance"] == pytest.approx(
            np.linalg.norm(feature_expectation(mdp, own) - mean_feature_counts(mdp, result.mixed))
        )
    # Theorem 1's prediction only where the relearned features match the data.
    assert np.isnan(metrics["theorem1_prediction"]) == (name == "bayesian" or name == "robust_maxent")


class Recording(BayesianIRL):
    """Bayesian IRL that remembers the trajectories each fit was handed."""

    def fit(self, mdp, mu_hat, demos=None):
        self.seen = [*getattr(self, "seen", []), demos]
        return super().fit(mdp, mu_hat, demos)


def test_bayesian_irl_learns_from_the_trajectories_a_filter_keeps():
    learner = Recording(samples=20, warmup=20)
    kept = point(learner, SpectralFilter(threshold=1.0, max_removed=0.3))
    mask = kept.defended.kept
    assert mask is not None and not mask.all()
    first = learner.seen[0]  # the point's own fit (the clean reference's come after)
    np.testing.assert_array_equal(first.states, kept.mixed.states[mask])
    np.testing.assert_array_equal(first.actions, kept.mixed.actions[mask])


@pytest.mark.parametrize(
    "name, defence, message",
    [
        ("bayesian", TrimmedMean(), "handed a feature estimate alone"),
        ("bayesian", Partition(groups=3), "defence=partition"),
        ("projection", Partition(groups=3), "defence=partition"),
    ],
)
def test_a_defence_that_does_not_apply_to_a_learner_is_refused_by_name(name, defence, message):
    with pytest.raises(LearnerInputError, match=f"learner={name} .*{message}"):
        point(LEARNERS[name], defence)


def test_robust_maxent_takes_the_partition_defence():
    assert np.isfinite(point(LEARNERS["robust_maxent"], Partition(groups=3)).metrics["return_deployed"])
    assert np.isfinite(point(LEARNERS["robust_maxent"], NoDefence()).metrics["return_relearned"])
