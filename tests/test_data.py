import numpy as np
import pytest

from advirl.data import (
    Trajectories,
    feature_counts,
    mean_feature_counts,
    mix,
    n_contaminated,
    sample_trajectories,
    trajectory_returns,
)
from advirl.envs import cliffworld, fourrooms
from advirl.planning import feature_expectation, policy_return, soft_value_iteration, uniform_policy
from tests.conftest import random_mdp

N = 5000


@pytest.mark.parametrize("make", [cliffworld, fourrooms, lambda: random_mdp(4, discount=0.9)])
def test_monte_carlo_return_matches_exact_return(make):
    mdp = make()
    pi = soft_value_iteration(mdp).policy
    traj = sample_trajectories(mdp, pi, N, np.random.default_rng(1))
    returns = trajectory_returns(mdp, traj)
    stderr = returns.std(ddof=1) / np.sqrt(N)
    # 4 standard errors: a false alarm about once in 16000 runs at a fixed seed.
    assert abs(returns.mean() - policy_return(mdp, pi)) <= 4 * stderr + 1e-12


@pytest.mark.parametrize("make", [cliffworld, lambda: random_mdp(5, n_features=3, discount=0.95)])
def test_sampled_feature_counts_match_feature_expectation(make):
    mdp = make()
    pi = soft_value_iteration(mdp).policy
    traj = sample_trajectories(mdp, pi, N, np.random.default_rng(2))
    counts = feature_counts(mdp, traj)
    stderr = counts.std(axis=0, ddof=1) / np.sqrt(N)
    mu = feature_expectation(mdp, pi)
    # 4 standard errors, plus a 4/N term for features so rare that the sample never saw them.
    scale = mdp.discounts.sum() * np.abs(mdp.features).max()
    assert np.all(np.abs(counts.mean(axis=0) - mu) <= 4 * stderr + 4 * scale / N)


def test_feature_counts_and_returns_match_an_explicit_sum():
    mdp = random_mdp(6, n_features=3, discount=0.9)
    traj = sample_trajectories(mdp, uniform_policy(mdp), 7, np.random.default_rng(4))
    explicit = np.array(
        [[sum(0.9**t * mdp.features[s, k] for t, s in enumerate(row[:-1])) for k in range(3)] for row in traj.states]
    )
    np.testing.assert_allclose(feature_counts(mdp, traj), explicit, rtol=1e-12)
    np.testing.assert_allclose(mean_feature_counts(mdp, traj), explicit.mean(axis=0), rtol=1e-12)
    rewards = np.array([sum(0.9**t * mdp.reward[s] for t, s in enumerate(row[:-1])) for row in traj.states])
    np.testing.assert_allclose(trajectory_returns(mdp, traj), rewards, rtol=1e-12)


def test_samples_follow_the_dynamics_and_are_seeded():
    mdp = cliffworld()
    pi = uniform_policy(mdp)
    a = sample_trajectories(mdp, pi, 200, np.random.default_rng(3))
    b = sample_trajectories(mdp, pi, 200, np.random.default_rng(3))
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert a.states.shape == (200, 11) and a.actions.shape == (200, 10)
    assert np.all(a.states[:, 0] == 0)
    # Every sampled step has positive probability under P.
    assert np.all(mdp.dense_transitions()[a.states[:, :-1], a.actions, a.states[:, 1:]] > 0)


@pytest.mark.parametrize("make", [lambda: fourrooms(slip=0.2), lambda: random_mdp(7, discount=0.9)])
def test_next_states_are_the_draws_of_an_inverse_cdf_over_the_dense_row(make):
    # The reference: one uniform per episode and step, and the first state of the whole
    # row P(.|s, a) whose cumulative probability reaches u * total.
    mdp = make()
    pi = soft_value_iteration(mdp).policy
    traj = sample_trajectories(mdp, pi, 300, np.random.default_rng(8))
    rng = np.random.default_rng(8)
    states = np.empty_like(traj.states)

    def draw(cdf):
        return np.minimum((cdf < rng.random(len(cdf))[:, None] * cdf[:, -1:]).sum(axis=1), cdf.shape[1] - 1)

    states[:, 0] = draw(np.broadcast_to(np.cumsum(mdp.initial), (300, mdp.n_states)))
    for t in range(mdp.horizon):
        s, a = states[:, t], draw(np.cumsum(pi[t, states[:, t]], axis=1))
        assert np.array_equal(a, traj.actions[:, t])
        states[:, t + 1] = draw(np.cumsum(mdp.dense_transitions()[s, a], axis=1))
    np.testing.assert_array_equal(states, traj.states)


def test_deterministic_policy_is_followed():
    mdp = fourrooms()
    pi = np.zeros((mdp.horizon, mdp.n_states, mdp.n_actions))
    pi[..., 2] = 1.0  # always down
    traj = sample_trajectories(mdp, pi, 10, np.random.default_rng(0))
    assert np.all(traj.actions == 2)


@pytest.mark.parametrize("delta, expected", [(0.0, 0), (0.1, 100), (0.25, 250), (1.0, 1000), (0.0005, 1)])
def test_mix_counts(delta, expected):
    assert n_contaminated(1000, delta) == expected


def _labelled(first_id, n, T=10):
    """``n`` trajectories whose every state is the trajectory's own id, so rows can be told apart."""
    ids = np.arange(first_id, first_id + n)
    return Trajectories(np.repeat(ids[:, None], T + 1, axis=1), np.zeros((n, T), dtype=int))


def test_mix_draws_each_part_without_replacement():
    expert, other = _labelled(0, 20), _labelled(1000, 30)
    mixed, is_other = mix(expert, other, 0.25, np.random.default_rng(1))
    kept, taken = mixed.states[~is_other, 0], mixed.states[is_other, 0]
    assert len(mixed) == 20 and len(taken) == 5 and np.all(is_other[-5:]) and not is_other[:-5].any()
    assert len(set(kept)) == 15 and set(kept) <= set(range(20))  # 15 distinct expert trajectories
    assert len(set(taken)) == 5 and set(taken) <= set(range(1000, 1030))  # 5 distinct others
    again, _ = mix(expert, other, 0.25, np.random.default_rng(1))
    other_seed, _ = mix(expert, other, 0.25, np.random.default_rng(2))
    np.testing.assert_array_equal(again.states, mixed.states)
    assert not np.array_equal(other_seed.states, mixed.states)
    # Over many draws every expert trajectory is dropped sometimes: the subset is random, not a prefix.
    dropped = set()
    for seed in range(50):
        m, flag = mix(expert, other, 0.25, np.random.default_rng(seed))
        dropped |= set(range(20)) - set(m.states[~flag, 0])
    assert dropped == set(range(20))


@pytest.mark.parametrize("delta", [-0.1, 1.5])
def test_mix_rejects_bad_delta(delta):
    mdp = cliffworld()
    t = sample_trajectories(mdp, uniform_policy(mdp), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="delta"):
        mix(t, t, delta, np.random.default_rng(0))


def test_trajectories_validate_shapes():
    with pytest.raises(ValueError, match=r"\(N, T\+1\)"):
        Trajectories(np.zeros((3, 4), dtype=int), np.zeros((3, 4), dtype=int))
    with pytest.raises(ValueError, match="integer"):
        Trajectories(np.zeros((3, 4)), np.zeros((3, 3)))
