"""The deployment on thin data (advirl.evaluation): a cell seen once off the expert's path
draws the unregularised greedy policy, and the remedies (``learner.l2``, the pessimistic
deployment) do not go there; the thin-share diagnostic against its definition."""

import numpy as np
import pytest

from advirl.attackers import LearnerAwareAttacker, NoAttacker
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld
from advirl.envs.gridworld import gridworld
from advirl.errors import ConfigError
from advirl.evaluation import Evaluator, pessimistic_reward, thin_share, visit_counts
from advirl.experiment import run_point
from advirl.learners import MaxEntIRL
from advirl.planning import occupancy, policy_return, soft_value_iteration, value_iteration

ROOM = "########\n#S.....#\n#......#\n#......#\n#.....G#\n########\n"


@pytest.fixture(scope="module")
def thin_room():
    """A 4 × 6 room, T = 14: 30 soft-expert demonstrations from S (top left) to G (bottom
    right), of which one passes cell (1, 5) on the top row, far from the diagonal, once."""
    mdp = gridworld(ROOM, horizon=14)
    expert = soft_value_iteration(mdp, alpha=1.0).policy
    demos = sample_trajectories(mdp, expert, 30, np.random.default_rng(193))
    thin_cell = int(np.flatnonzero((mdp.grid.cells == (1, 5)).all(axis=1))[0])
    return mdp, demos, thin_cell


def test_a_cell_seen_once_draws_the_unregularised_greedy_policy_and_the_remedies_do_not(thin_room):
    mdp, demos, thin_cell = thin_room
    assert visit_counts(mdp, demos)[thin_cell] == 1
    optimal = policy_return(mdp, value_iteration(mdp).policy)
    mu = mean_feature_counts(mdp, demos)
    plain = MaxEntIRL().fit(mdp, mu)
    rng = np.random.default_rng(0)
    policy, metrics = Evaluator().evaluate(mdp, plain.reward, rng, Evaluator().thin(mdp, demos))
    D = occupancy(mdp, policy)[0]
    assert D[-1, thin_cell] == 1.0 and metrics["return_deployed"] < optimal  # it walks there and stays
    assert thin_share(mdp, policy, Evaluator().thin(mdp, demos)) > 0.5
    remedies = [
        (Evaluator(), MaxEntIRL(l2=0.01).fit(mdp, mu).reward),  # the Gaussian prior's MAP fit
        (Evaluator(pessimistic=True), plain.reward),  # the same fit, deployed pessimistically
    ]
    for evaluator, reward in remedies:
        policy, metrics = evaluator.evaluate(mdp, reward, rng, evaluator.thin(mdp, demos))
        assert occupancy(mdp, policy)[0][:, thin_cell].sum() == 0.0
        assert metrics["return_deployed"] == pytest.approx(optimal)


def test_the_pessimistic_reward_lowers_exactly_the_thin_cells_to_the_fits_minimum():
    reward = np.array([0.5, -2.0, 3.0, 1.0])
    thin = np.array([False, False, True, True])
    np.testing.assert_array_equal(pessimistic_reward(reward, thin), [0.5, -2.0, -2.0, -2.0])


def test_visit_counts_and_the_thin_share_follow_their_definitions(thin_room):
    mdp, demos, _ = thin_room
    counts = np.zeros(mdp.n_states)
    for states in demos.states:
        for s in states[: mdp.horizon]:  # s_T ends the episode: not a visit
            counts[s] += 1
    np.testing.assert_array_equal(visit_counts(mdp, demos), counts)
    assert counts.sum() == len(demos) * mdp.horizon
    policy = soft_value_iteration(mdp, alpha=1.0).policy
    thin = counts < 5
    D = occupancy(mdp, policy)[0]
    assert thin_share(mdp, policy, thin) == pytest.approx(sum(D[t, thin].sum() for t in range(mdp.horizon)) / 14)
    assert thin_share(mdp, policy, np.ones(mdp.n_states, bool)) == pytest.approx(1.0)


def test_every_run_logs_the_thin_share_and_a_clean_run_deploys_as_before():
    mdp = cliffworld()
    args = dict(delta=0.0, epsilon=1.0, n_demos=50, seed=0)
    point = run_point(mdp, NoAttacker(), MaxEntIRL(), Evaluator(), **args)
    np.testing.assert_array_equal(point.deployed_policy, value_iteration(mdp, point.learned.reward).policy)
    thin = Evaluator().thin(mdp, point.mixed)
    assert point.metrics["deployed_thin_share"] == pytest.approx(thin_share(mdp, point.deployed_policy, thin))
    pessimistic = run_point(mdp, NoAttacker(), MaxEntIRL(), Evaluator(pessimistic=True), **args)
    expected = pessimistic_reward(point.learned.reward, thin)
    np.testing.assert_array_equal(pessimistic.deployed_policy, value_iteration(mdp, expected).policy)
    assert pessimistic.metrics["return_relearned"] == point.metrics["return_relearned"]  # the fit is unchanged


def test_bad_settings_and_an_attack_that_cannot_model_the_pessimistic_deployment_are_refused():
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match=rf"evaluator\.thin_visits: must be an integer >= 1, got {bad}"):
            Evaluator(thin_visits=bad)
    with pytest.raises(ConfigError, match=r"does not model evaluator\.pessimistic=true"):
        run_point(
            cliffworld(),
            LearnerAwareAttacker(),
            MaxEntIRL(),
            Evaluator(pessimistic=True),
            delta=0.1,
            epsilon=1.0,
            n_demos=20,
            seed=0,
        )
