import numpy as np
import pytest

from advirl.attackers import QCLPAttacker
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld, fourrooms
from advirl.errors import LearnerDivergedError
from advirl.evaluation import Evaluator, deploy
from advirl.experiment import run_point
from advirl.learners import MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import (
    feature_expectation,
    occupancy,
    policy_return,
    soft_model,
    soft_value_iteration,
    value_iteration,
)
from tests.conftest import random_mdp


@pytest.mark.parametrize("l2", [0.0, 0.3])
def test_gradient_matches_central_differences(l2):
    mdp = random_mdp(11, n_states=5, n_actions=3, horizon=4, n_features=3, discount=0.9)
    mu_hat = feature_expectation(mdp, soft_value_iteration(mdp).policy) + 0.05
    learner = MaxEntIRL(l2=l2)
    w = np.random.default_rng(0).normal(size=3)
    _, grad = learner._objective(mdp, mu_hat, w)
    h = 1e-6
    numeric = [
        (learner._objective(mdp, mu_hat, w + h * e)[0] - learner._objective(mdp, mu_hat, w - h * e)[0]) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)


def test_log_partition_is_the_soft_value_and_its_gradient_the_features():
    mdp = random_mdp(3, n_features=2)
    w = np.array([0.3, -0.7])
    model = soft_model(mdp, w)
    h = 1e-6
    numeric = [
        (soft_model(mdp, w + h * e).log_partition - soft_model(mdp, w - h * e).log_partition) / (2 * h)
        for e in np.eye(2)
    ]
    np.testing.assert_allclose(model.features, numeric, rtol=1e-6)


@pytest.mark.parametrize("make", [cliffworld, lambda: random_mdp(2), lambda: random_mdp(5, n_features=4, discount=0.9)])
def test_recovers_the_soft_expert_from_exact_features(make):
    mdp = make()
    expert = soft_value_iteration(mdp).policy
    res = MaxEntIRL(tol=1e-7, max_iter=5000).fit(mdp, feature_expectation(mdp, expert))
    assert res.converged and res.gap <= 1e-7
    # A feature gap of 1e-7 pins the policy to 1e-3 wherever the state has mass >= 1e-4;
    # below that the features barely depend on the policy at all.
    D, _ = occupancy(mdp, expert)
    reach = D >= 1e-4
    assert np.abs(res.policy[reach] - expert[reach]).max() <= 1e-3


def test_learner_never_sees_the_true_reward():
    mdp = cliffworld()
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    scrambled = TabularMDP(mdp.transitions, mdp.initial, mdp.horizon, mdp.features, -mdp.reward_weights * 7)
    np.testing.assert_array_equal(MaxEntIRL().fit(mdp, mu).weights, MaxEntIRL().fit(scrambled, mu).weights)


def test_deployed_policy_is_near_optimal_on_sampled_expert_data():
    mdp = cliffworld()
    expert = soft_value_iteration(mdp).policy
    mu = mean_feature_counts(mdp, sample_trajectories(mdp, expert, 1000, np.random.default_rng(0)))
    res = MaxEntIRL().fit(mdp, mu)
    optimal = policy_return(mdp, value_iteration(mdp).policy)
    deployed = policy_return(mdp, deploy(mdp, res.reward))
    assert res.converged
    assert deployed >= optimal - 0.03 * abs(optimal)


def _assert_theorem1(result, mdp):
    m = result.metrics
    assert result.learned.converged
    # |μ(ŵ)·w* − μ̂·w*| ≤ ‖w*‖_1 ‖μ(ŵ) − μ̂‖_∞: the tolerance the learner's gap implies.
    bound = np.abs(mdp.reward_weights).sum() * m["learner_gap"]
    assert abs(m["return_relearned"] - m["theorem1_prediction"]) <= bound + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_theorem1_on_random_mdps(seed):
    mdp = random_mdp(20 + seed, n_states=5, n_actions=3, horizon=4)
    res = run_point(
        mdp, QCLPAttacker(), MaxEntIRL(tol=1e-4), Evaluator(n_eval=10), delta=0.3, epsilon=0.5, n_demos=200, seed=seed
    )
    _assert_theorem1(res, mdp)


@pytest.mark.parametrize("make, epsilon", [(cliffworld, 1.0), (fourrooms, 5.0)])
def test_theorem1_on_both_worlds(make, epsilon):
    mdp = make()
    res = run_point(
        mdp, QCLPAttacker(), MaxEntIRL(), Evaluator(n_eval=100), delta=0.25, epsilon=epsilon, n_demos=300, seed=1
    )
    _assert_theorem1(res, mdp)


def test_both_optimisers_agree():
    mdp = random_mdp(8, n_features=3)
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    a = MaxEntIRL(tol=1e-5).fit(mdp, mu)
    b = MaxEntIRL(optimizer="gradient", lr=0.05, tol=1e-5, max_iter=20000).fit(mdp, mu)
    assert a.converged and b.converged
    np.testing.assert_allclose(a.policy, b.policy, atol=1e-4)
    assert b.trace[-1] >= b.trace[0]


@pytest.mark.parametrize("optimizer", ["lbfgs", "gradient"])
def test_iterations_count_the_steps_taken(optimizer):
    mdp = cliffworld()
    # At μ̂ = μ(0) the starting point is optimal: no step is taken.
    at_start = MaxEntIRL(optimizer=optimizer).fit(mdp, soft_model(mdp, np.zeros(mdp.n_features)).features)
    assert at_start.converged and at_start.iterations == 0
    # A run cut off by max_iter has taken exactly max_iter steps.
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    for cap in (1, 3):
        cut = MaxEntIRL(optimizer=optimizer, max_iter=cap, tol=1e-12).fit(mdp, mu)
        assert not cut.converged and cut.iterations == cap


def test_nan_from_a_huge_learning_rate_raises():
    mdp = cliffworld()
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    with pytest.raises(LearnerDivergedError, match=r"lower `learner\.lr`"):
        MaxEntIRL(optimizer="gradient", step="plain", lr=1e300, weight_bound=np.inf, max_iter=5).fit(mdp, mu)


def test_bad_learner_options_raise():
    with pytest.raises(ValueError, match="optimizer"):
        MaxEntIRL(optimizer="newton")
    with pytest.raises(ValueError, match=r"learner\.tol"):
        MaxEntIRL(tol=0)


def test_run_point_is_deterministic_and_the_attack_degrades_the_relearned_policy():
    mdp = cliffworld()
    kwargs = dict(epsilon=1.0, n_demos=1000, seed=0)
    parts = (mdp, QCLPAttacker(), MaxEntIRL(), Evaluator())
    clean = run_point(*parts, delta=0.0, **kwargs).metrics
    a = run_point(*parts, delta=0.1, **kwargs).metrics
    b = run_point(*parts, delta=0.1, **kwargs).metrics
    timing = {"learner_seconds", "attack_solve_time"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    assert a["return_relearned"] < clean["return_relearned"]
    assert a["return_deployed"] <= clean["return_deployed"]
