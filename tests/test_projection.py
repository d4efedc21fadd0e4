"""Apprenticeship learning by projection: its iteration bound, and the mixture it deploys."""

import math

import numpy as np
import pytest

from advirl.learners import ProjectionIRL
from advirl.learners.projection import occupancy_policy
from advirl.planning import feature_expectation, occupancy, policy_return, soft_value_iteration, value_iteration
from tests.conftest import random_mdp


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("tol", [0.3, 0.05])
def test_the_distance_reaches_t_within_the_iteration_bound(seed, tol):
    mdp = random_mdp(seed, n_states=6, n_actions=3, horizon=5)
    rng = np.random.default_rng(seed)
    mu = feature_expectation(mdp, soft_value_iteration(mdp, 2 * rng.normal(size=mdp.n_states)).policy)
    # One-hot features: each μ(π) is a distribution over states times T, so the achievable
    # set's diameter D is at most √2·T, and t_i² ≤ D²/i.
    bound = math.ceil(2 * mdp.horizon**2 / tol**2)
    fit = ProjectionIRL(tol=tol, max_iter=bound).fit(mdp, mu)
    assert fit.converged and fit.iterations <= bound
    assert np.linalg.norm(feature_expectation(mdp, fit.deployed) - mu) <= tol + 1e-9
    # The distances fall monotonically (each step projects onto a segment that holds μ̄).
    assert np.all(np.diff(fit.trace) <= 1e-12)


def test_the_deployed_mixture_has_the_mixed_occupancy_and_the_tracked_distance():
    mdp = random_mdp(7, n_states=6, n_actions=3, horizon=5)
    rng = np.random.default_rng(0)
    policies = np.stack([value_iteration(mdp, rng.normal(size=mdp.n_states)).policy for _ in range(3)])
    weights = np.array([0.5, 0.3, 0.2])
    expected = sum(w * occupancy(mdp, p)[1] for w, p in zip(weights, policies, strict=True))
    mixed = occupancy_policy(expected)
    np.testing.assert_allclose(occupancy(mdp, mixed)[1], expected, atol=1e-12)
    np.testing.assert_allclose(mixed.sum(axis=2), 1.0)
    returns = [policy_return(mdp, p) for p in policies]
    assert policy_return(mdp, mixed) == pytest.approx(weights @ returns, abs=1e-12)

    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    fit = ProjectionIRL(tol=0.05).fit(mdp, mu)
    assert np.linalg.norm(feature_expectation(mdp, fit.deployed) - mu) == pytest.approx(fit.metrics["distance"])
    assert fit.policy is fit.deployed and set(fit.also) == {"last_greedy"}
    # The last greedy policy is optimal for the last w: no policy scores more under it.
    best = fit.weights @ feature_expectation(mdp, fit.also["last_greedy"])
    for other in [fit.deployed, *policies]:
        assert fit.weights @ feature_expectation(mdp, other) <= best + 1e-9


def test_data_outside_the_achievable_set_end_unconverged_at_their_nearest_achievable_point():
    mdp = random_mdp(1, n_states=4, n_actions=2, horizon=3)
    target = np.full(4, 10.0)  # Σ_s μ_s = 40 ≠ T: no policy comes closer than the shift along 1
    fit = ProjectionIRL(tol=1e-3, max_iter=25).fit(mdp, target)
    assert not fit.converged and fit.iterations <= 25
    # Every achievable μ has Σ_s μ_s = T, so the distance is at least ‖target − its shift onto that plane‖.
    floor = abs(target.sum() - mdp.horizon) / 2.0  # ‖·‖₂ of a shift along (1, 1, 1, 1)/2
    assert fit.metrics["distance"] >= floor - 1e-9


@pytest.mark.parametrize("settings, message", [({"tol": 0}, "learner.tol"), ({"max_iter": 0}, "learner.max_iter")])
def test_bad_settings_are_refused_by_name(settings, message):
    with pytest.raises(ValueError, match=message):
        ProjectionIRL(**settings)
