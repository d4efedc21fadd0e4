"""Defences: each estimator against a closed form or a brute force, the filters on planted
adversaries, the partition's certificate, Theorem 1 relative to the defended estimate, and
the errors of bad settings."""

import numpy as np
import pytest
from scipy.optimize import minimize

from advirl.attackers import QCLPAttacker, RandomAttacker
from advirl.data import mix, sample_trajectories
from advirl.defences import (
    GeometricMedian,
    LikelihoodFilter,
    MedianOfMeans,
    NoDefence,
    Partition,
    SpectralFilter,
    TrimmedMean,
    defence_metrics,
)
from advirl.defences.base import affine_projection
from advirl.defences.metrics import certified_states
from advirl.defences.partition import hash_groups
from advirl.defences.robust_mean import geometric_median, median_of_means, trimmed_mean
from advirl.envs import cliffworld, gridworld
from advirl.evaluation import Evaluator
from advirl.experiment import demonstrations, run_point
from advirl.learners import MaxEntIRL
from advirl.planning import occupancy, soft_value_iteration
from tests.conftest import random_mdp

# --- the estimators on synthetic data ---


def test_trimmed_mean_removes_planted_outliers_exactly():
    rng = np.random.default_rng(0)
    clean = rng.normal(size=(180, 4))
    # 10 outliers far above and 10 far below in every coordinate: trimming 10 of 200 per
    # side (beta = 0.05) removes exactly them, leaving the clean mean.
    planted = np.concatenate([clean, np.full((10, 4), 1e6), np.full((10, 4), -1e6)])
    np.testing.assert_allclose(trimmed_mean(planted, 0.05), clean.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(trimmed_mean(clean, 0.0), clean.mean(axis=0), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_geometric_median_agrees_with_a_general_minimiser(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.normal(size=(60, 3)), rng.normal(loc=5.0, size=(15, 3))])

    def total(m):
        return np.linalg.norm(x - m, axis=1).sum()

    ours = geometric_median(x, tol=1e-12)
    ref = minimize(total, x.mean(axis=0), method="Nelder-Mead", options=dict(xatol=1e-10, fatol=1e-12, maxiter=20000))
    assert total(ours) <= ref.fun + 1e-9
    np.testing.assert_allclose(ours, ref.x, atol=1e-5)


def test_geometric_median_of_a_point_with_many_copies_is_that_point():
    # Weiszfeld's weights are floored, so the iterate may sit on a data point.
    x = np.concatenate([np.zeros((10, 2)), np.eye(2), -np.eye(2)])
    np.testing.assert_allclose(geometric_median(x), [0.0, 0.0], atol=1e-9)


def test_median_of_means_resists_a_minority_of_corrupted_blocks():
    # Minsker (2015), Lemma 2.1: if more than (1 - a)k of the k block means lie within r of
    # c, the geometric median lies within C_a r of c, C_a = (1 - a) / sqrt(1 - 2a).
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1000, 5))
    x[:3] = 1e4  # three points: at most 3 of 10 blocks corrupted
    blocks, a = 10, 0.3
    perm = np.random.default_rng(7).permutation(len(x))
    means = np.stack([x[p].mean(axis=0) for p in np.array_split(perm, blocks)])
    clean = np.array([not np.isin(p, [0, 1, 2]).any() for p in np.array_split(perm, blocks)])
    assert clean.sum() > (1 - a) * blocks
    r = np.linalg.norm(means[clean], axis=1).max()
    mom = median_of_means(x, blocks, np.random.default_rng(7))
    assert np.linalg.norm(mom) <= (1 - a) / np.sqrt(1 - 2 * a) * r
    assert np.linalg.norm(x.mean(axis=0)) > 10  # the plain mean is carried away


def test_spectral_filter_removes_a_planted_cluster_and_keeps_a_clean_sample():
    from advirl.defences.filters import spectral_filter

    rng = np.random.default_rng(0)
    clean = rng.normal(size=(950, 6))
    direction = rng.normal(size=6)
    # 5% at 12 standard deviations: the variance along it is ~1 + 0.05·144; the filter stops
    # once the cluster left inflates it by less than threshold - 1 = 1, i.e. below 0.7% of
    # the points, and its last round takes 1% of them.
    cluster = 12.0 * direction / np.linalg.norm(direction) + 0.3 * rng.normal(size=(50, 6))
    kept = spectral_filter(np.concatenate([clean, cluster]), threshold=2.0, step=0.01, max_removed=0.5)
    assert not kept[950:].any()  # every planted point removed
    assert kept[:950].mean() >= 0.95
    assert spectral_filter(clean, threshold=2.0, step=0.01, max_removed=0.5).all()


def test_affine_projection_restores_the_identities_every_row_satisfies():
    rng = np.random.default_rng(0)
    rows = rng.dirichlet(np.ones(5), size=40) * 3.0  # every row sums to 3
    projected = affine_projection(np.full(5, 1.0), rows)
    assert projected.sum() == pytest.approx(3.0, abs=1e-12)
    inside = rows[:10].mean(axis=0)
    np.testing.assert_allclose(affine_projection(inside, rows), inside, atol=1e-12)


# --- on CliffWorld demonstrations ---


@pytest.fixture(scope="module")
def cliff_demos():
    mdp = cliffworld()
    return mdp, demonstrations(mdp, RandomAttacker(), 100.0, 500, seed=0)  # the uniform-policy adversary


# The likelihood filter catches uniform trajectories in CliffWorld. The spectral filter
# needs them to move the counts along one direction: in Four Rooms they stay in the first
# room while the expert crosses to the goal; in CliffWorld they scatter over several cliff
# cells, and it finds about half of them at delta = 0.1 (docs/guide/defences.md).
@pytest.mark.parametrize("world, defence", [("cliffworld", LikelihoodFilter()), ("fourrooms", SpectralFilter())])
def test_filters_catch_a_uniform_policy_adversary(world, defence):
    mdp = cliffworld() if world == "cliffworld" else gridworld("fourrooms")
    demos = demonstrations(mdp, RandomAttacker(), 1e3, 500, seed=0)
    # A large budget leaves the max-entropy adversary the uniform policy itself.
    np.testing.assert_allclose(demos.attack.policy, 1 / mdp.n_actions, atol=1e-9)
    mixed, is_adv = mix(demos.expert, demos.adversary, 0.1, np.random.default_rng(1))
    defended = defence.defend(mdp, mixed, MaxEntIRL(), np.random.default_rng(2))
    found = defence_metrics(mdp, defended, is_adv)
    assert found["filter_recall"] >= 0.95
    assert found["kept_fraction"] == pytest.approx(defended.kept.mean())


#: The bound on a filter's clean cost, as a share of the optimal-minus-uniform return span.
CLEAN_COST_BOUND = 0.02


@pytest.mark.parametrize("defence", [LikelihoodFilter(), SpectralFilter()], ids=repr)
def test_filters_cost_little_on_clean_data(cliff_demos, defence):
    mdp, demos = cliff_demos
    point = run_point(
        mdp,
        QCLPAttacker(),
        MaxEntIRL(),
        Evaluator(n_eval=10),
        delta=0.0,
        epsilon=100.0,
        n_demos=500,
        seed=0,
        defence=defence,
        demos=demos,
    )
    span = point.metrics["return_optimal"] - point.metrics["return_uniform"]
    assert abs(point.metrics["defence_clean_cost"]) <= CLEAN_COST_BOUND * span
    assert np.isnan(point.metrics["filter_recall"])  # no adversary to recall at delta = 0


ALL = [
    NoDefence(),
    TrimmedMean(),
    MedianOfMeans(),
    GeometricMedian(),
    SpectralFilter(),
    LikelihoodFilter(rounds=2),
    Partition(groups=5),
]


@pytest.mark.parametrize("defence", ALL, ids=repr)
def test_theorem1_holds_relative_to_the_defended_estimate(defence):
    # relearned return = w*ᵀμ(ŵ), so |relearned − w*ᵀμ̂_defended| <= ‖w*‖_1 · ‖μ(ŵ) − μ̂_defended‖_∞
    # (Hölder), and the learner's gap bounds the last factor (for a partition, per group).
    mdp = cliffworld()
    attacker = QCLPAttacker()
    demos = demonstrations(mdp, attacker, 2.0, 300, seed=1)
    point = run_point(
        mdp,
        attacker,
        MaxEntIRL(),
        Evaluator(n_eval=10),
        delta=0.25,
        epsilon=2.0,
        n_demos=300,
        seed=1,
        defence=defence,
        demos=demos,
    )
    m = point.metrics
    assert abs(m["theorem1_error"]) <= np.abs(mdp.reward_weights).sum() * point.learned.gap + 1e-9
    assert m["theorem1_prediction"] == pytest.approx(mdp.reward_weights @ point.defended.estimate)
    if isinstance(defence, NoDefence):  # the mix's mean is achievable: the error is within the learner's tol
        assert abs(m["theorem1_error"]) <= np.abs(mdp.reward_weights).sum() * 1e-3
        assert m["defence_clean_cost"] == 0.0


def test_the_clean_cost_is_the_same_seed_at_delta_zero():
    mdp = cliffworld()
    attacker, learner, evaluator = QCLPAttacker(), MaxEntIRL(), Evaluator(n_eval=10)
    demos = demonstrations(mdp, attacker, 2.0, 300, seed=3)

    def deployed(delta, defence):
        return run_point(
            mdp,
            attacker,
            learner,
            evaluator,
            delta=delta,
            epsilon=2.0,
            n_demos=300,
            seed=3,
            defence=defence,
            demos=demos,
        ).metrics

    expected = deployed(0.0, TrimmedMean())["return_deployed"] - deployed(0.0, NoDefence())["return_deployed"]
    assert deployed(0.25, TrimmedMean())["defence_clean_cost"] == pytest.approx(expected, abs=1e-12)


def test_partition_groups_follow_content():
    mdp = cliffworld()
    expert = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 400, np.random.default_rng(0))
    key = b"k" * 16
    groups = hash_groups(expert, 40, key)
    order = np.random.default_rng(1).permutation(len(expert))
    np.testing.assert_array_equal(hash_groups(expert[order], 40, key), groups[order])


def test_partition_certificate_is_sound_when_the_adversary_replaces_demonstrations():
    # Small random worlds with random experts (votes spread over actions) and N = k = 10,
    # so that one replaced demonstration moves two groups' votes: at every certified
    # (t, s) the deployed action must be the clean data's vote (the replaced expert
    # demonstrations put back), with the same key.
    learner, checked = MaxEntIRL(), 0
    unsound_if_insertion = 0  # what counting m = min(k, n), right only for added data, would certify wrongly
    for seed in range(300):
        mdp = random_mdp(seed, n_states=3, n_actions=2, horizon=3)
        rng = np.random.default_rng(seed)
        expert = sample_trajectories(mdp, rng.dirichlet(np.ones(2), size=(3, 3)), 10, rng)
        adversary = sample_trajectories(mdp, rng.dirichlet(np.full(2, 0.3), size=(3, 3)), 10, rng)
        replaced = 1 + seed % 2
        mixed, is_adv = mix(expert, adversary, replaced / 10, rng)
        defence = Partition(groups=10 + 2 * (seed % 3))
        poisoned = defence.defend(mdp, mixed, learner, np.random.default_rng(seed + 1000))
        clean = defence.defend(mdp, expert, learner, np.random.default_rng(seed + 1000))
        agrees = poisoned.deployed_policy.argmax(-1) == clean.deployed_policy.argmax(-1)
        certified = certified_states(poisoned, int(is_adv.sum()))
        assert agrees[certified].all(), f"seed {seed}: certified (t, s) {np.argwhere(certified & ~agrees).tolist()}"
        checked += int(certified.sum())
        unsound_if_insertion += int(((poisoned.vote_margin > 2 * replaced) & ~agrees).sum())
        found = defence_metrics(mdp, poisoned, is_adv)
        visits = occupancy(mdp, poisoned.deployed_policy)[0]
        assert found["certified_fraction"] == pytest.approx((visits * certified).sum() / mdp.horizon)
    assert checked > 100 and unsound_if_insertion > 0  # the sample certifies states, and has teeth


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: TrimmedMean(beta=0.5), r"defence.beta: must lie in \[0, 0.5\), got 0.5"),
        (lambda: TrimmedMean(beta=-0.1), r"defence.beta: must lie in \[0, 0.5\)"),
        (lambda: MedianOfMeans(blocks=0), r"defence.blocks: must be an integer >= 1, got 0"),
        (lambda: Partition(groups=0), r"defence.groups: must be an integer >= 1, got 0"),
        (lambda: LikelihoodFilter(fraction=1.0), r"defence.fraction: must lie in \[0, 1\), got 1.0"),
        (lambda: LikelihoodFilter(rounds=0), r"defence.rounds: must be an integer >= 1"),
        (lambda: SpectralFilter(threshold=0.5), r"defence.threshold: must be >= 1"),
        (lambda: SpectralFilter(max_removed=1.0), r"defence.max_removed: must lie in \[0, 1\)"),
        (lambda: GeometricMedian(tol=0.0), r"defence.tol: must be > 0"),
    ],
)
def test_bad_settings_raise_naming_the_value(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_median_of_means_needs_as_many_points_as_blocks():
    with pytest.raises(ValueError, match="10 blocks need at least as many points, got 4"):
        median_of_means(np.zeros((4, 2)), 10, np.random.default_rng(0))


def test_no_defence_hands_the_learner_the_mixed_mean_bit_for_bit(cliff_demos):
    from advirl.data import mean_feature_counts

    mdp, demos = cliff_demos
    mixed, _ = mix(demos.expert, demos.adversary, 0.25, np.random.default_rng(0))
    defended = NoDefence().defend(mdp, mixed, MaxEntIRL(), np.random.default_rng(0))
    mu_mix = mean_feature_counts(mdp, mixed)
    np.testing.assert_array_equal(defended.estimate, mu_mix)
    np.testing.assert_array_equal(defended.learned.weights, MaxEntIRL().fit(mdp, mu_mix).weights)
