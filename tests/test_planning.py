import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from advirl.envs import cliffworld, fourrooms, gridworld
from advirl.planning import (
    check_policy,
    entropy_regularised_model,
    entropy_regularised_partition,
    feature_expectation,
    occupancy,
    policy_return,
    soft_model,
    soft_models,
    soft_partitions,
    soft_value_iteration,
    uniform_policy,
    value_iteration,
)
from tests.conftest import random_mdp


def _brute_force_optimum(mdp):
    """Best return over all deterministic time-indexed policies (tiny MDPs only)."""
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    best = -np.inf
    for choice in itertools.product(range(A), repeat=T * S):
        pi = np.zeros((T, S, A))
        pi[np.repeat(np.arange(T), S), np.tile(np.arange(S), T), choice] = 1.0
        best = max(best, policy_return(mdp, pi))
    return best


def test_value_iteration_matches_brute_force():
    mdp = random_mdp(7, n_states=3, n_actions=2, horizon=3)
    plan = value_iteration(mdp)
    assert plan.values[0] @ mdp.initial == pytest.approx(_brute_force_optimum(mdp))
    assert policy_return(mdp, plan.policy) == pytest.approx(plan.values[0] @ mdp.initial)


def test_value_iteration_breaks_ties_to_lowest_action():
    mdp = random_mdp(0)
    plan = value_iteration(mdp, reward=np.zeros(mdp.n_states))
    assert np.all(plan.policy[..., 0] == 1.0)


@pytest.mark.parametrize("make", [cliffworld, fourrooms, lambda: random_mdp(3, discount=0.9)])
def test_soft_value_iteration_tends_to_value_iteration(make):
    mdp = make()
    hard = value_iteration(mdp)
    gaps = []
    for alpha in [1.0, 0.1, 0.01]:
        soft = soft_value_iteration(mdp, alpha=alpha)
        gap = soft.values - hard.values
        # 0 <= V_soft - V_hard <= α log(A) Σ_t γ^t.
        assert gap.min() >= -1e-9
        assert gap.max() <= alpha * np.log(mdp.n_actions) * mdp.discounts.sum() + 1e-9
        gaps.append(gap.max())
    assert gaps[0] > gaps[1] > gaps[2]
    near_hard = soft_value_iteration(mdp, alpha=1e-3).policy
    assert policy_return(mdp, near_hard) == pytest.approx(policy_return(mdp, hard.policy), abs=0.05)


@pytest.mark.parametrize("alpha", [0.7, 1.0, 3.0])
def test_soft_value_iteration_matches_a_dense_logsumexp_recursion(small_mdp, alpha):
    mdp = small_mdp
    soft = soft_value_iteration(mdp, alpha=alpha)
    # The recursion of the docstring, written independently on the dense (S, A, S) tensor.
    V = np.zeros(mdp.n_states)
    for t in range(mdp.horizon - 1, -1, -1):
        Q = mdp.reward[:, None] + mdp.discount * np.einsum("sap,p->sa", mdp.dense_transitions(), V)
        V = alpha * logsumexp(Q / alpha, axis=1)
        np.testing.assert_allclose(soft.values[t], V, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(soft.policy[t], np.exp((Q - V[:, None]) / alpha), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(soft.policy.sum(axis=2), 1.0, atol=1e-12)


@pytest.mark.parametrize("make", [cliffworld, fourrooms])
def test_occupancy_conserves_flow(make):
    mdp = make()
    pi = soft_value_iteration(mdp).policy
    D, x = occupancy(mdp, pi)
    np.testing.assert_allclose(D.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(x.sum(axis=2), D)
    np.testing.assert_allclose(D[0], mdp.initial)
    # Bellman flow, written with the dense tensor rather than the sparse matrix.
    np.testing.assert_allclose(D[1:], np.einsum("tsa,sap->tp", x[:-1], mdp.dense_transitions()), atol=1e-12)


def _enumerate_trajectories(mdp, policy):
    """Every state-action path with its probability (tiny MDPs only): ``[(prob, states)]``."""
    paths = [(p, (s,)) for s, p in enumerate(mdp.initial) if p > 0]
    for t in range(mdp.horizon):
        paths = [
            (p * policy[t, states[-1], a] * mdp.dense_transitions()[states[-1], a, s2], (*states, s2))
            for p, states in paths
            for a in range(mdp.n_actions)
            for s2 in range(mdp.n_states)
        ]
    return paths


@pytest.mark.parametrize("discount", [1.0, 0.8])
def test_return_and_features_match_a_sum_over_every_trajectory(discount):
    mdp = random_mdp(12, n_states=3, n_actions=2, horizon=3, n_features=2, discount=discount)
    pi = soft_value_iteration(mdp, alpha=0.5).policy
    paths = _enumerate_trajectories(mdp, pi)
    assert sum(p for p, _ in paths) == pytest.approx(1.0)
    weights = discount ** np.arange(mdp.horizon)
    features = sum(p * weights @ mdp.features[list(states[:-1])] for p, states in paths)
    returns = sum(p * weights @ mdp.reward[list(states[:-1])] for p, states in paths)
    np.testing.assert_allclose(feature_expectation(mdp, pi), features, rtol=1e-12)
    assert policy_return(mdp, pi) == pytest.approx(returns, rel=1e-12)
    # For the optimal deterministic policy the return is p0 · V_0.
    hard = value_iteration(mdp)
    assert policy_return(mdp, hard.policy) == pytest.approx(mdp.initial @ hard.values[0])


def test_check_policy_rejects_bad_rows():
    mdp = random_mdp(0)
    pi = uniform_policy(mdp)
    pi[2, 1, 0] += 0.1
    with pytest.raises(ValueError, match=r"row \(t=2, s=1\)"):
        check_policy(mdp, pi)
    with pytest.raises(ValueError, match="expected shape"):
        check_policy(mdp, pi[:-1])
    with pytest.raises(ValueError, match="alpha"):
        soft_value_iteration(mdp, alpha=0.0)


@pytest.mark.parametrize("make", [cliffworld, fourrooms, lambda: random_mdp(3, n_features=4, discount=0.9)])
def test_a_batch_of_soft_models_is_bit_for_bit_each_alone(make):
    mdp = make()
    weights = np.random.default_rng(0).normal(scale=2.0, size=(5, mdp.n_features))
    batch = soft_models(mdp, weights)
    for k, w in enumerate(weights):
        alone = soft_model(mdp, w)
        assert alone.log_partition == batch.log_partition[k]
        assert np.array_equal(alone.features, batch.features[k]) and np.array_equal(alone.policy, batch.model(k).policy)
    # and the soft model is the dense recursion's: log Z = p0·V_0, μ = Σ_t γ^t D_t φ
    plan = soft_value_iteration(mdp, mdp.features @ weights[0])
    assert batch.log_partition[0] == pytest.approx(mdp.initial @ plan.values[0], rel=1e-12)
    np.testing.assert_allclose(batch.features[0], feature_expectation(mdp, plan.policy), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="weights"):
        soft_models(mdp, weights[:, :-1])


SLIPPERY_ROOMS = "#######\n#S...B#\n#.#.#.#\n#...B.#\n#.#..G#\n#######"


@pytest.mark.parametrize(
    "make",
    [
        cliffworld,
        fourrooms,
        lambda: gridworld(SLIPPERY_ROOMS, horizon=9, slip=0.2, discount=0.9),
        lambda: random_mdp(3, n_features=4, discount=0.9),
    ],
)
def test_partitions_on_the_reachable_pairs_are_bit_for_bit_the_full_passes(make):
    mdp = make()
    reachable = mdp.reachable()
    D, _ = occupancy(mdp, uniform_policy(mdp))
    assert np.array_equal(reachable, D > 0)  # the uniform policy visits exactly what can be reached
    weights = np.random.default_rng(1).normal(scale=2.0, size=(6, mdp.n_features))
    log_partition, features = soft_partitions(mdp, weights)
    full = soft_models(mdp, weights)
    assert np.array_equal(log_partition, full.log_partition) and np.array_equal(features, full.features)
    reward, tau = mdp.features @ weights[0], 0.3
    value, mu = entropy_regularised_partition(mdp, reward, tau)
    model = entropy_regularised_model(mdp, reward, tau)
    assert value == model.log_partition and np.array_equal(mu, model.features)
    with pytest.raises(ValueError, match="weights"):
        soft_partitions(mdp, weights[:, :-1])
