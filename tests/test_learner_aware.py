"""The learner-aware attack: its derivatives against finite differences, its answer against
a brute-force search on tiny worlds, against the QCLP it starts from, and its bad inputs."""

import itertools

import numpy as np
import pytest
from scipy.spatial import Delaunay

from advirl.attackers import LearnerAwareAttacker, QCLPAttacker, Victim
from advirl.attackers.learner_aware import expected_deployed_return, features_of, smoothed_gradient
from advirl.envs import cliffworld
from advirl.errors import ConfigError
from advirl.evaluation import deploy
from advirl.learners import MaxEntIRL, RobustMaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import (
    feature_expectation,
    occupancy,
    policy_return,
    soft_model,
    soft_value_iteration,
    uniform_policy,
)
from advirl.sensitivity import feature_jacobian, return_gradient
from tests.conftest import random_mdp


@pytest.mark.parametrize("n_features", [None, 3])
def test_feature_jacobian_is_the_derivative_of_the_soft_features_and_a_covariance(small_mdp, n_features):
    mdp = small_mdp if n_features is None else random_mdp(7, n_features=n_features, discount=0.9)
    w = np.random.default_rng(1).normal(size=mdp.n_features)
    H = feature_jacobian(mdp, w)
    h = 1e-6
    numeric = np.stack(
        [(soft_model(mdp, w + h * e).features - soft_model(mdp, w - h * e).features) / (2 * h) for e in np.eye(len(w))],
        axis=1,
    )
    np.testing.assert_allclose(H, numeric, atol=1e-8)
    np.testing.assert_allclose(H, H.T, atol=1e-12)  # a Fisher matrix: symmetric, positive semi-definite
    assert np.linalg.eigvalsh(H).min() > -1e-10
    if n_features is None:  # one-hot: a constant added to every weight changes no policy
        np.testing.assert_allclose(H @ np.ones(len(w)), 0.0, atol=1e-10)
    np.testing.assert_allclose(feature_jacobian(mdp, w, np.array([2, 0])), H[:, [2, 0]], atol=1e-15)


@pytest.mark.parametrize("discount", [1.0, 0.8])
def test_feature_jacobian_is_the_covariance_of_feature_counts_and_score_by_enumeration(discount):
    """Stochastic dynamics: ``H = Cov(Φ, G)`` over every trajectory, and with ``γ = 1`` the
    Fisher matrix ``E[G Gᵀ]``, though not the covariance of the feature counts."""
    base = random_mdp(3, n_states=3, n_actions=2, horizon=3, discount=discount)
    start = np.eye(3)[0]  # one start state: with deterministic dynamics H would be Cov(Φ)
    mdp = TabularMDP(base.transitions, start, 3, base.features, base.reward_weights, discount=discount)
    w = np.random.default_rng(4).normal(size=mdp.n_features)
    h = 1e-6
    log_pi = np.log(soft_model(mdp, w).policy)  # (T, S, A)
    score = np.stack(  # ∂ log π_t(a|s) / ∂ŵ_k by central differences, (T, S, A, d)
        [
            (np.log(soft_model(mdp, w + h * e).policy) - np.log(soft_model(mdp, w - h * e).policy)) / (2 * h)
            for e in np.eye(len(w))
        ],
        axis=-1,
    )
    S, A, T = mdp.n_states, mdp.n_actions, mdp.horizon
    P = mdp.transitions.toarray().reshape(S, A, S)  # row s·A + a
    probability, counts, scores = [], [], []
    for states in itertools.product(range(S), repeat=T):
        for actions in itertools.product(range(A), repeat=T):
            p = mdp.initial[states[0]] * np.prod([np.exp(log_pi[t, states[t], actions[t]]) for t in range(T)])
            p *= np.prod([P[states[t], actions[t], states[t + 1]] for t in range(T - 1)])
            probability.append(p)
            counts.append(sum(discount**t * mdp.features[states[t]] for t in range(T)))
            scores.append(sum(score[t, states[t], actions[t]] for t in range(T)))
    p, Phi, G = np.array(probability), np.array(counts), np.array(scores)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    mean = p @ Phi
    np.testing.assert_allclose(mean, soft_model(mdp, w).features, atol=1e-12)
    np.testing.assert_allclose(p @ G, 0.0, atol=1e-8)  # a score has mean zero
    H = feature_jacobian(mdp, w)
    np.testing.assert_allclose(H, (Phi - mean).T @ (p[:, None] * G), atol=1e-7)
    if discount == 1.0:
        np.testing.assert_allclose(H, G.T @ (p[:, None] * G), atol=1e-7)
        covariance = (Phi - mean).T @ (p[:, None] * (Phi - mean))
        assert np.abs(H - covariance).max() > 1e-3  # stochastic dynamics: not the counts' covariance


@pytest.mark.parametrize("temperature", [1.0, 0.2])
def test_return_gradient_is_the_derivative_of_the_soft_policys_true_return(small_mdp, temperature):
    reward = np.random.default_rng(2).normal(size=small_mdp.n_states)

    def true_return(r):
        return policy_return(small_mdp, soft_value_iteration(small_mdp, r, alpha=temperature).policy)

    value, gradient = return_gradient(small_mdp, reward, temperature)
    h = 1e-6
    numeric = [(true_return(reward + h * e) - true_return(reward - h * e)) / (2 * h) for e in np.eye(len(reward))]
    assert value == pytest.approx(true_return(reward), abs=1e-12)
    np.testing.assert_allclose(gradient, numeric, atol=1e-8)


def _tiny_point(seed, delta):
    """A 4-state world (T = 4) whose expected mixture every state visits: the learner's box never binds."""
    mdp = random_mdp(seed, n_states=4, n_actions=2, horizon=4)
    mu_expert = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    mu_attack = feature_expectation(mdp, uniform_policy(mdp))
    return mdp, mu_expert, mu_attack, (1 - delta) * mu_expert + delta * mu_attack


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("temperature", [0.5, 0.1])
def test_smoothed_objective_gradient_matches_finite_differences_of_the_whole_pipeline(seed, temperature):
    delta = 0.3
    mdp, _, mu_attack, mu_mix = _tiny_point(seed, delta)
    learner = MaxEntIRL(tol=1e-10, precondition=False)

    def pipeline(mu_a):  # the learner's fit to the mixture, deployed soft at β, scored under w*
        mix = mu_mix + delta * (mu_a - mu_attack)
        fit = learner.fit(mdp, mix)
        assert fit.converged
        return policy_return(mdp, soft_value_iteration(mdp, fit.reward, alpha=temperature).policy)

    fit = learner.fit(mdp, mu_mix)
    assert np.abs(fit.weights).max() < learner.weight_bound / 2
    value, grad_mix = smoothed_gradient(mdp, learner, fit, temperature)
    assert value == pytest.approx(pipeline(mu_attack), abs=1e-9)
    rng = np.random.default_rng(seed)
    h = 1e-4
    for _ in range(3):  # directions that keep Σ_s μ_s = T, as the attack set does
        v = rng.normal(size=mdp.n_features)
        v -= v.mean()
        numeric = (pipeline(mu_attack + h * v) - pipeline(mu_attack - h * v)) / (2 * h)
        assert delta * grad_mix @ v == pytest.approx(numeric, abs=1e-5)


def _avoidable(seed, discount):
    """A 4-state world whose state 3 only action 0 reaches: data that never take it leave
    its weight at the learner's box bound."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(4, 0.5), size=(4, 2))
    P[:, 1, 3] = 0.0
    P /= P.sum(axis=2, keepdims=True)
    p0 = np.array([0.4, 0.3, 0.3, 0.0])
    mdp = TabularMDP(P, p0, 4, np.eye(4), rng.normal(size=4), discount=discount)
    avoid = np.zeros((4, 4, 2))
    avoid[..., 1] = 1.0
    return mdp, feature_expectation(mdp, avoid)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("l2, discount", [(0.0, 1.0), (0.3, 0.9)])
def test_the_gradient_holds_weights_at_the_box_and_takes_the_l2_term(seed, l2, discount):
    mdp, mu = _avoidable(seed, discount)
    assert mu[3] == 0
    learner = MaxEntIRL(tol=1e-10, precondition=False, l2=l2)
    delta, beta = 0.3, 0.2

    def pipeline(mu_a):
        fit = learner.fit(mdp, mu_a)
        assert fit.converged
        return policy_return(mdp, soft_value_iteration(mdp, fit.reward, alpha=beta).policy)

    fit = learner.fit(mdp, mu)
    if l2 == 0:  # the unvisited state's weight sits at the bound, and has no derivative
        assert fit.weights[3] == -learner.weight_bound
    _, grad = smoothed_gradient(mdp, learner, fit, beta)
    rng = np.random.default_rng(seed)
    h = 1e-4
    for _ in range(3):  # directions that keep the state unvisited and Σ_s μ_s fixed
        v = np.append(rng.normal(size=3), 0.0)
        v[:3] -= v[:3].mean()
        numeric = (pipeline(mu + delta * h * v) - pipeline(mu - delta * h * v)) / (2 * h)
        assert delta * grad @ v == pytest.approx(numeric, abs=1e-5)


def test_under_soft_deployment_the_gradient_is_the_true_reward_as_theorem_1_says():
    mdp, _, _, mu_mix = _tiny_point(3, 0.25)
    learner = MaxEntIRL(tol=1e-10, precondition=False)
    _, grad = smoothed_gradient(mdp, learner, learner.fit(mdp, mu_mix), 1.0)
    centred = np.eye(mdp.n_features) - 1 / mdp.n_features  # the directions the attack set moves in
    np.testing.assert_allclose(centred @ grad, centred @ mdp.reward_weights, atol=1e-7)


def _deterministic_features(mdp):
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    t, s = np.repeat(np.arange(T), S), np.tile(np.arange(S), T)
    found = []
    for actions in itertools.product(range(A), repeat=T * S):
        policy = np.zeros((T, S, A))
        policy[t, s, actions] = 1.0
        found.append(feature_expectation(mdp, policy))
    return np.array(found)


@pytest.mark.parametrize("seed", [0, 5, 7])
def test_the_attack_matches_a_brute_force_search_of_the_attack_set_on_tiny_worlds(seed):
    # 3 states, one-hot: the attack set is the 2-D convex hull of the deterministic policies'
    # features (Σ_s μ_s = T) cut by the ball; the deployed return is piecewise constant on it.
    mdp = random_mdp(seed, n_states=3, n_actions=2, horizon=3)
    hull_points = _deterministic_features(mdp)
    hull = Delaunay(hull_points[:, :2])
    expert = soft_value_iteration(mdp).policy
    mu_expert = feature_expectation(mdp, expert)
    learner = MaxEntIRL(tol=1e-8)
    grid = np.linspace(hull_points.min(axis=0), hull_points.max(axis=0), 61)
    for delta, epsilon in [(0.3, 0.5), (0.5, 1.0)]:
        points = np.array([(a, b, mdp.horizon - a - b) for a in grid[:, 0] for b in grid[:, 1]])
        inside = (hull.find_simplex(points[:, :2]) >= 0) & (np.linalg.norm(points - mu_expert, axis=1) <= epsilon)
        fits = learner.fit_many(mdp, (1 - delta) * mu_expert + delta * points[inside])
        brute = min(policy_return(mdp, deploy(mdp, fit.reward, "greedy")) for fit in fits)
        victim = Victim(delta, learner, "greedy")
        found = LearnerAwareAttacker(starts=16).attack(
            mdp, mu_expert, epsilon, expert_policy=expert, victim=victim, rng=np.random.default_rng(seed)
        )
        assert found.objective <= brute + 1e-9, (delta, epsilon)
        assert found.distance <= epsilon * (1 + 1e-6)
        # Its score is the pipeline's own: the victim's fit to the expected mixture, deployed.
        assert expected_deployed_return(mdp, mu_expert, found.policy, victim) == pytest.approx(found.objective)


@pytest.fixture(scope="module")
def cliff_point():
    mdp = cliffworld()
    expert = soft_value_iteration(mdp).policy
    return mdp, expert, feature_expectation(mdp, expert)


@pytest.mark.parametrize("delta, epsilon", [(0.1, 5.0), (0.4, 1.0)])
def test_on_cliffworld_the_attack_is_feasible_and_never_weaker_than_the_qclp_it_starts_from(
    cliff_point, delta, epsilon
):
    mdp, expert, mu_expert = cliff_point
    victim = Victim(delta, MaxEntIRL(), "greedy")
    found = LearnerAwareAttacker().attack(mdp, mu_expert, epsilon, expert_policy=expert, victim=victim)
    qclp = QCLPAttacker().attack(mdp, mu_expert, epsilon, expert_policy=expert)
    qclp_score = expected_deployed_return(mdp, mu_expert, qclp.policy, victim)
    assert found.diagnostics["attack_expected_deployed_qclp"] == pytest.approx(qclp_score)
    assert found.objective == found.diagnostics["attack_expected_deployed"] <= qclp_score
    assert found.objective == pytest.approx(expected_deployed_return(mdp, mu_expert, found.policy, victim))
    # The answer is an occupancy of its own policy: flow conserved, within the budget.
    np.testing.assert_allclose(occupancy(mdp, found.policy)[1], found.occupancy, atol=1e-12)
    np.testing.assert_allclose(found.occupancy.sum(axis=(1, 2)), 1.0, atol=1e-12)
    assert np.linalg.norm(features_of(mdp, found.occupancy) - mu_expert) <= epsilon * (1 + 1e-6)
    assert found.distance <= epsilon * (1 + 1e-6) and found.status == "searched"


@pytest.mark.parametrize("delta", [0.1, 0.4])
def test_under_soft_deployment_the_answer_is_the_qclps_as_theorem_1_says(cliff_point, delta):
    mdp, expert, mu_expert = cliff_point
    qclp = QCLPAttacker().attack(mdp, mu_expert, 5.0, expert_policy=expert)
    victim = Victim(delta, MaxEntIRL(), "soft")
    found = LearnerAwareAttacker().attack(mdp, mu_expert, 5.0, expert_policy=expert, victim=victim)
    # The soft objective is w*ᵀμ_mix, which the QCLP minimises: no step improves on it
    # beyond the learner's tolerance (its fits match features to 1e-3, in the sup norm).
    assert found.objective >= expected_deployed_return(mdp, mu_expert, qclp.policy, victim) - 1e-2
    assert found.true_return == pytest.approx(qclp.true_return, abs=1e-2 / delta)


def test_bad_inputs_are_refused_naming_the_value(cliff_point):
    mdp, expert, mu_expert = cliff_point
    attacker = LearnerAwareAttacker()
    with pytest.raises(ValueError, match="victim=Victim"):
        attacker.attack(mdp, mu_expert, 1.0, expert_policy=expert)
    with pytest.raises(ConfigError, match="robust_maxent"):
        attacker.attack(mdp, mu_expert, 1.0, victim=Victim(0.1, RobustMaxEntIRL(radius=0.5), "greedy"))
    with pytest.raises(ValueError, match=r"victim\.deploy"):
        attacker.attack(mdp, mu_expert, 1.0, victim=Victim(0.1, MaxEntIRL(), "stochastic"))
    for settings, key in [
        ({"temperatures": []}, "temperatures"),
        ({"temperatures": [0.1, -1]}, "temperatures"),
        ({"steps": 0}, "steps"),
        ({"line_search": 1.5}, "line_search"),
        ({"starts": -1}, "starts"),
        ({"gap_tol": -1e-3}, "gap_tol"),
    ]:
        with pytest.raises(ConfigError, match=rf"attacker\.{key}"):
            LearnerAwareAttacker(**settings)
