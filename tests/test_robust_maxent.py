"""Robust MaxEnt IRL: MaxEnt at β = 0, the uniform policy inside the ball, the ball's boundary
outside it, and the dual program (maximum causal entropy within the ball) solved by cvxpy."""

import numpy as np
import pytest

from advirl.attackers import RandomAttacker
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld
from advirl.learners import MaxEntIRL, RobustMaxEntIRL
from advirl.planning import feature_expectation, soft_model, soft_value_iteration
from tests.conftest import random_mdp

NORMS = [1.0, 2.0, np.inf]


def world_and_data(seed=3):
    mdp = random_mdp(seed, n_states=5, n_actions=3, horizon=4)
    rng = np.random.default_rng(seed)
    # An achievable feature expectation: the soft policy of a random reward.
    return mdp, feature_expectation(mdp, soft_value_iteration(mdp, rng.normal(size=mdp.n_states)).policy)


@pytest.mark.parametrize("norm", NORMS)
def test_radius_zero_is_maxent_bit_for_bit(norm):
    mdp, mu = world_and_data()
    a, b = MaxEntIRL().fit(mdp, mu), RobustMaxEntIRL(radius=0.0, norm=norm).fit(mdp, mu)
    assert np.array_equal(a.weights, b.weights) and np.array_equal(a.policy, b.policy)
    assert a.iterations == b.iterations and b.converged


@pytest.mark.parametrize("norm", NORMS)
def test_the_uniform_policy_exactly_when_the_data_lie_within_the_ball_of_it(norm):
    mdp, mu = world_and_data()
    distance = np.linalg.norm(mu - soft_model(mdp, np.zeros(mdp.n_features)).features, ord=norm)
    assert distance > 0.1
    inside = RobustMaxEntIRL(radius=1.01 * distance, norm=norm).fit(mdp, mu)
    assert np.all(inside.weights == 0) and inside.converged
    outside = RobustMaxEntIRL(radius=0.8 * distance, norm=norm, tol=1e-6).fit(mdp, mu)
    assert np.abs(outside.weights).max() > 1e-3 and outside.converged
    # Off the kink the optimum sits on the boundary: ‖μ(ŵ) − μ̂‖_p = β.
    reached = np.linalg.norm(soft_model(mdp, outside.weights).features - mu, ord=norm)
    assert reached == pytest.approx(0.8 * distance, rel=1e-4)


@pytest.mark.parametrize("norm", NORMS)
@pytest.mark.parametrize("fraction", [0.2, 0.6])
def test_the_fitted_policy_is_the_most_random_policy_within_the_ball(norm, fraction):
    """The dual: maximum causal entropy subject to ‖μ(π) − μ̂‖_p ≤ β, solved by the
    constrained random baseline's cvxpy program at ε = β."""
    mdp, mu = world_and_data(5)
    radius = fraction * np.linalg.norm(mu - soft_model(mdp, np.zeros(mdp.n_features)).features, ord=norm)
    fit = RobustMaxEntIRL(radius=radius, norm=norm, tol=1e-7).fit(mdp, mu)
    program = RandomAttacker(norm=norm).attack(mdp, mu, radius, rng=np.random.default_rng(0))
    np.testing.assert_allclose(
        feature_expectation(mdp, fit.policy), feature_expectation(mdp, program.policy), atol=2e-4
    )


@pytest.mark.parametrize("norm", NORMS)
@pytest.mark.parametrize("fraction", [0.95, 0.99])
def test_data_just_outside_the_ball_are_fitted_to_its_boundary_on_cliffworld(norm, fraction):
    """CliffWorld's visit counts differ by orders of magnitude across states: a start that
    followed a scaled gradient out of ŵ = 0 would find no ascent for a radius this close."""
    mdp = cliffworld()
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 200, np.random.default_rng(0))
    mu = mean_feature_counts(mdp, demos)
    distance = np.linalg.norm(mu - soft_model(mdp, np.zeros(mdp.n_features)).features, ord=norm)
    fit = RobustMaxEntIRL(radius=fraction * distance, norm=norm, tol=1e-6).fit(mdp, mu)
    reached = np.linalg.norm(soft_model(mdp, fit.weights).features - mu, ord=norm)
    assert fit.converged and np.any(fit.weights) and reached == pytest.approx(fraction * distance, rel=1e-4)


def test_a_box_that_binds_everywhere_ends_the_p1_search_at_the_box():
    mdp, mu = world_and_data()
    fit = RobustMaxEntIRL(radius=0.01, norm=1, weight_bound=0.05).fit(mdp, mu)
    assert fit.metrics["norm_bound"] == 0.05 and np.abs(fit.weights).max() == pytest.approx(0.05) and fit.converged


@pytest.mark.parametrize("norm", [2.0, np.inf])
def test_the_objective_gradient_matches_central_differences(norm):
    mdp, mu = world_and_data()
    learner = RobustMaxEntIRL(radius=0.3, norm=norm)
    rng = np.random.default_rng(1)
    # In the optimiser's variables: ŵ itself for p = 2, the split (a, b) ≥ 0 for p = ∞.
    u = rng.normal(size=mdp.n_features) if norm == 2 else rng.uniform(0.1, 1.0, size=2 * mdp.n_features)

    def objective(u):
        model = soft_model(mdp, learner._lift(u))
        return learner._objective(mu, (model.log_partition, model.features), u)

    h = 1e-6
    numeric = [(objective(u + h * e)[0] - objective(u - h * e)[0]) / (2 * h) for e in np.eye(len(u))]
    np.testing.assert_allclose(objective(u)[1], numeric, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"norm": 3}, "learner.norm"),
        ({"radius": -1}, "learner.radius"),
        ({"optimizer": "gradient"}, "learner.optimizer"),
        ({"l2": 0.1}, "learner.l2"),
    ],
)
def test_bad_settings_are_refused_by_name(settings, message):
    with pytest.raises(ValueError, match=message):
        RobustMaxEntIRL(**settings)
