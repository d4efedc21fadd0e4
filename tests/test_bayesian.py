"""Bayesian IRL: its likelihood against a brute force, its posterior mean against numerical
integration on a 2-state world, the chain diagnostics against closed forms, and its refusals."""

import numpy as np
import pytest
from scipy.optimize import minimize

from advirl.data import Trajectories, mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld
from advirl.envs.gridworld import gridworld
from advirl.errors import LearnerInputError
from advirl.learners import BayesianIRL, MaxEntIRL
from advirl.learners.bayesian import action_counts, fold, reflected
from advirl.learners.mcmc import effective_sample_size, split_rhat
from advirl.mdp import TabularMDP
from advirl.planning import soft_value_iteration
from tests.conftest import random_mdp


def brute_log_likelihood(mdp, demos, weights, beta, soft=False):
    """``Σ_n Σ_t log π^β_t(a | s)`` for each row of ``weights``, with ``Q*`` (``soft``: the soft
    ``Q`` at temperature ``1/β``) by explicit backward induction and the demonstrations walked
    one step at a time."""
    P = mdp.transitions.toarray().reshape(mdp.n_states, mdp.n_actions, mdp.n_states)  # row s·A + a
    r = np.atleast_2d(weights) @ mdp.features.T  # (K, S)
    q, v = [None] * mdp.horizon, np.zeros_like(r)
    for t in reversed(range(mdp.horizon)):
        q[t] = r[:, :, None] + mdp.discount * np.einsum("sap,kp->ksa", P, v)
        v = np.log(np.exp(beta * q[t]).sum(axis=2)) / beta if soft else q[t].max(axis=2)
    total = np.zeros(len(r))
    for states, actions in zip(demos.states, demos.actions, strict=True):
        for t, (s, a) in enumerate(zip(states[:-1], actions, strict=True)):
            logits = beta * q[t][:, s]
            total += logits[:, a] - np.log(np.exp(logits).sum(axis=1))
    return total


@pytest.mark.parametrize("likelihood", ["optimal", "soft"])
def test_the_batched_likelihood_is_the_brute_force_one(likelihood):
    mdp = random_mdp(4, n_states=5, n_actions=3, horizon=4, discount=0.9)
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 7, np.random.default_rng(0))
    learner = BayesianIRL(beta=1.7, likelihood=likelihood)
    weights = np.random.default_rng(1).normal(size=(3, mdp.n_features))
    found = learner.log_likelihood(mdp.without_reward(), action_counts(mdp, demos), weights)
    brute = brute_log_likelihood(mdp, demos, weights, 1.7, soft=likelihood == "soft")
    np.testing.assert_allclose(found, brute, rtol=1e-12)


def test_the_soft_policy_is_soft_value_iterations_at_temperature_one_over_beta():
    mdp = random_mdp(3, n_states=5, n_actions=3, horizon=4, discount=0.9)
    w = np.random.default_rng(2).normal(size=mdp.n_features)
    found = BayesianIRL(beta=2.5, likelihood="soft").boltzmann_policy(mdp, w)
    np.testing.assert_allclose(found, soft_value_iteration(mdp, mdp.features @ w, alpha=0.4).policy, rtol=1e-12)


def test_the_soft_posteriors_mode_is_maxents_fit_with_l2_one_over_n_sigma_squared():
    # A deterministic corridor with one start, γ = 1: there the soft log-likelihood is N (w·μ̂ − log Z(w)).
    mdp = gridworld("#######\n#S...G#\n#.#...#\n#######\n", horizon=6)
    assert mdp.discount == 1.0 and (mdp.transitions.max(axis=1).toarray() == 1).all()
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 40, np.random.default_rng(3))
    sigma = 0.7
    learner = BayesianIRL(likelihood="soft", prior_scale=sigma)
    world, counts = mdp.without_reward(), action_counts(mdp, demos)
    fit = MaxEntIRL(l2=1 / (len(demos) * sigma**2), tol=1e-9).fit(mdp, mean_feature_counts(mdp, demos))
    # The log posterior's gradient vanishes at MaxEnt's fit: N times MaxEnt's own gradient.
    _, grad = learner.log_likelihood_gradient(world, counts, fit.weights[None])
    np.testing.assert_allclose(grad[0] - fit.weights / sigma**2, 0.0, atol=len(demos) * 1e-8)
    mode, _ = learner._laplace(world, counts)  # L-BFGS-B's mode, to its tolerance
    np.testing.assert_allclose(mode, fit.weights, atol=1e-3)


def two_state_world():
    """State 0 and 1; action 0 stays, action 1 switches (with a 10% slip); T = 2, start in 0."""
    stay, switch = np.eye(2), np.array([[0.0, 1.0], [1.0, 0.0]])
    P = np.stack([0.9 * stay + 0.1 * switch, 0.9 * switch + 0.1 * stay], axis=1)  # (S, A, S)
    return TabularMDP(P, np.array([1.0, 0.0]), 2, np.eye(2), np.zeros(2), name="two_states")


@pytest.mark.parametrize(
    "prior, sampler, samples, likelihood",
    [
        ("gaussian", "hmc", 3000, "optimal"),
        ("box", "hmc", 3000, "optimal"),
        ("gaussian", "mh", 20000, "optimal"),
        ("box", "mh", 20000, "optimal"),
        ("gaussian", "hmc", 3000, "soft"),
    ],
)
def test_the_posterior_mean_matches_numerical_integration_on_two_states(prior, sampler, samples, likelihood):
    mdp = two_state_world()
    demos = Trajectories(
        np.array([[0, 1, 1], [0, 1, 1], [0, 0, 1], [0, 1, 0]]), np.array([[1, 0], [1, 0], [1, 1], [1, 0]])
    )
    learner = BayesianIRL(
        beta=1.0,
        likelihood=likelihood,
        prior=prior,
        prior_scale=2.0,
        sampler=sampler,
        chains=4,
        samples=samples,
        warmup=1000,
    )
    # Numerical integration on a grid over the prior's support (±5σ for the Gaussian).
    edge = 10.0 if prior == "gaussian" else 2.0
    axis = np.linspace(-edge, edge, 401)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    log_post = brute_log_likelihood(mdp, demos, grid, 1.0, soft=likelihood == "soft") + learner.log_prior(grid)
    density = np.exp(log_post - log_post.max())
    density /= density.sum()
    mean = density @ grid
    spread = np.sqrt(density @ (grid - mean) ** 2)

    fit = learner.fit(mdp, mean_feature_counts(mdp, demos), demos)
    standard_error = spread / np.sqrt(fit.metrics["ess"])
    assert (
        fit.metrics["ess"] > 50 and fit.metrics["rhat"] < 1.1
    )  # mixed enough for the standard error to mean something
    assert np.all(np.abs(fit.weights - mean) < 5 * standard_error), (fit.weights, mean, standard_error)
    assert 0.1 < fit.metrics["acceptance"] < 0.95


@pytest.mark.slow
def test_a_box_prior_whose_mode_is_on_its_faces_does_not_freeze_the_chains():
    # CliffWorld, prior_scale = 3: most coordinates of the posterior mode lie on the box's
    # faces. Rejecting every proposal outside the box froze chains started there.
    mdp = cliffworld()
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 300, np.random.default_rng(0))
    learner = BayesianIRL(prior="box", prior_scale=3.0, samples=300, warmup=300)
    counts = action_counts(mdp, demos)

    def negative(w):
        value, grad = learner.log_likelihood_gradient(mdp.without_reward(), counts, w[None])
        return -value[0], -grad[0]

    mode = minimize(negative, np.zeros(mdp.n_features), jac=True, method="L-BFGS-B", bounds=[(-3.0, 3.0)] * 28).x
    assert np.mean(np.abs(mode) > 3.0 - 1e-6) > 0.5  # the posterior mode lies on the faces
    fit = learner.fit(mdp, mean_feature_counts(mdp, demos), demos)
    assert np.all(np.abs(fit.weights) < 3.0)
    # Moving (rejection left a step of 2e-16, R̂ 1e14, an ESS of 1), though not yet mixed at
    # this length (docs/guide/learners.md): what the converged flag then says.
    assert fit.metrics["step_size"] > 1e-2 and 0.5 < fit.metrics["acceptance"] < 0.99, fit.metrics
    assert fit.metrics["rhat"] < 1.2 and fit.metrics["ess"] > 10, fit.metrics
    assert fit.converged == (fit.metrics["rhat"] <= 1.05 and fit.metrics["ess"] >= 200)


def test_a_reflected_path_stays_in_the_box_keeps_its_speed_and_retraces_itself_reversed():
    # One dimension, by hand: from 0.5 at speed 1 for time 1 in [−1, 1], off the face at 1, back to 0.5.
    w, v = reflected(np.array([[0.5]]), np.array([[1.0]]), np.eye(1), 1.0)
    np.testing.assert_allclose([w[0, 0], v[0, 0]], [0.5, -1.0])
    rng = np.random.default_rng(5)
    d = 4
    root = np.linalg.cholesky(np.cov(rng.normal(size=(d, 50))))  # a dense metric
    start = rng.uniform(-1, 1, size=(6, d))
    velocity = 5 * rng.normal(size=(6, d))  # long enough to meet several faces
    end, final = reflected(start, velocity, root, 1.0, np.linspace(0.5, 2.0, 6))
    assert np.all(np.abs(end) <= 1.0 + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(final, axis=1), np.linalg.norm(velocity, axis=1))
    back, returned = reflected(end, -final, root, 1.0, np.linspace(0.5, 2.0, 6))
    np.testing.assert_allclose(back, start, atol=1e-10)
    np.testing.assert_allclose(-returned, velocity, atol=1e-10)
    np.testing.assert_allclose(fold(np.array([0.5, 1.5, -1.5, 3.5, 4.5]), 1.0), [0.5, 0.5, -0.5, -0.5, 0.5])


@pytest.mark.parametrize("likelihood", ["optimal", "soft"])
def test_the_likelihood_gradient_matches_central_differences(likelihood):
    mdp = random_mdp(4, n_states=5, n_actions=3, horizon=4, discount=0.9).without_reward()
    demos = sample_trajectories(mdp, soft_value_iteration(mdp, np.ones(5)).policy, 7, np.random.default_rng(0))
    learner, counts = BayesianIRL(beta=1.7, likelihood=likelihood), action_counts(mdp, demos)
    weights = np.random.default_rng(1).normal(size=(3, mdp.n_features))  # Q* has no ties here
    _, grad = learner.log_likelihood_gradient(mdp, counts, weights)
    h = 1e-6
    numeric = [
        (learner.log_likelihood(mdp, counts, weights + h * e) - learner.log_likelihood(mdp, counts, weights - h * e))
        / (2 * h)
        for e in np.eye(mdp.n_features)
    ]
    np.testing.assert_allclose(grad, np.stack(numeric, axis=1), rtol=1e-6, atol=1e-7)


def test_iid_draws_have_rhat_one_and_their_full_sample_size():
    draws = np.random.default_rng(0).normal(size=(4, 5000, 3))
    assert np.all(np.abs(split_rhat(draws) - 1) < 0.005)
    np.testing.assert_allclose(effective_sample_size(draws), 20000, rtol=0.1)


def test_an_ar1_chain_has_the_closed_form_sample_size():
    rho, n = 0.8, 40000
    rng = np.random.default_rng(1)
    draws = np.empty((2, n, 1))
    draws[:, 0] = rng.normal(size=(2, 1)) / np.sqrt(1 - rho**2)
    for i in range(1, n):
        draws[:, i] = rho * draws[:, i - 1] + rng.normal(size=(2, 1))
    np.testing.assert_allclose(effective_sample_size(draws), 2 * n * (1 - rho) / (1 + rho), rtol=0.15)


def test_chains_stuck_apart_have_a_large_rhat():
    draws = np.random.default_rng(2).normal(size=(2, 1000, 1)) + np.array([0.0, 3.0])[:, None, None]
    assert split_rhat(draws)[0] > 1.5


def test_the_chains_are_a_function_of_the_data():
    mdp = random_mdp(2, n_states=4, n_actions=2, horizon=3)
    rng = np.random.default_rng(0)
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 20, rng)
    learner = BayesianIRL(samples=50, warmup=50)
    mu = mean_feature_counts(mdp, demos)
    a, b = learner.fit(mdp, mu, demos), learner.fit(mdp, mu, demos)
    np.testing.assert_array_equal(a.weights, b.weights)
    other = learner.fit(mdp, mu, demos[:10])
    assert not np.array_equal(a.weights, other.weights)
    np.testing.assert_allclose(a.policy.sum(axis=2), 1.0)


def test_a_feature_estimate_alone_is_refused():
    mdp = random_mdp(2, n_states=4, n_actions=2, horizon=3)
    with pytest.raises(LearnerInputError, match="learner=bayesian learns from the demonstrations"):
        BayesianIRL().fit(mdp, np.ones(4))


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"chains": 1}, "learner.chains"),
        ({"prior": "laplace"}, "learner.prior"),
        ({"beta": 0}, "learner.beta"),
        ({"samples": 0}, "learner.samples"),
        ({"likelihood": "maxent"}, "learner.likelihood"),
    ],
)
def test_bad_settings_are_refused_by_name(settings, message):
    with pytest.raises(ValueError, match=message):
        BayesianIRL(**settings)
