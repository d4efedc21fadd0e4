"""The black-box adversary (advirl.attackers.knowledge): its estimators against closed
forms, its white box against today's attack, and its budget judged in the true world."""

import numpy as np
import pytest

from advirl.attackers import QCLPAttacker, SplitAttacker
from advirl.attackers.knowledge import (
    Knowledge,
    dynamics_error,
    empirical_policy,
    estimate_dynamics,
    estimate_reward,
    planned_and_executed,
    replace_world,
    reward_tolerance,
)
from advirl.data import Trajectories, mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld
from advirl.envs.gridworld import gridworld
from advirl.errors import ConfigError
from advirl.evaluation import Evaluator
from advirl.experiment import demonstrations, run_point
from advirl.learners import MaxEntIRL
from advirl.planning import (
    feature_expectation,
    occupancy,
    policy_return,
    soft_value_iteration,
    uniform_policy,
    value_iteration,
)
from tests.conftest import random_mdp


@pytest.fixture(scope="module")
def cliff():
    mdp = cliffworld()
    expert_policy = soft_value_iteration(mdp).policy
    expert = sample_trajectories(mdp, expert_policy, 300, np.random.default_rng(0))
    return mdp, expert_policy, expert, mean_feature_counts(mdp, expert)


def test_p_hat_is_the_observed_frequencies_with_the_prior():
    mdp = random_mdp(0, n_states=4, n_actions=2, horizon=3)
    seen = Trajectories(
        np.array([[0, 1, 1, 2], [0, 1, 3, 3], [2, 2, 2, 0]]), np.array([[1, 0, 0], [1, 0, 1], [0, 0, 1]])
    )
    prior, S, A = 0.5, 4, 2
    counts = np.zeros((S, A, S))
    for states, actions in zip(seen.states, seen.actions, strict=True):
        for t in range(3):
            counts[states[t], actions[t], states[t + 1]] += 1
    expected = (counts + prior) / (counts.sum(axis=2, keepdims=True) + S * prior)
    P_hat = estimate_dynamics(mdp, seen, prior, "all").toarray().reshape(S, A, S)
    np.testing.assert_allclose(P_hat, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(P_hat[3, 0], np.full(S, 1 / S))  # never observed: the prior


def test_a_local_prior_covers_the_cell_and_its_neighbours_and_counts_any_observed_successor():
    mdp = gridworld("#####\n#S.G#\n#####\n", horizon=2)  # three cells in a row: S=0, .=1, G=2
    seen = Trajectories(np.array([[0, 2, 2]]), np.array([[3, 0]]))  # 0 → 2 is not a neighbour's move
    P_hat = estimate_dynamics(mdp, seen, 1.0, "local").toarray().reshape(3, mdp.n_actions, 3)
    np.testing.assert_allclose(P_hat[1, 0], [1 / 3, 1 / 3, 1 / 3])  # unseen middle cell: itself and both sides
    np.testing.assert_allclose(P_hat[0, 0], [1 / 2, 1 / 2, 0])  # unseen left cell: itself and the middle
    np.testing.assert_allclose(P_hat[0, 3], [1 / 3, 1 / 3, 1 / 3])  # (1 + 0, 1, 0 + 1) / 3
    with pytest.raises(ConfigError, match="prior_support=local needs a grid world"):
        estimate_dynamics(random_mdp(0), seen, 1.0, "local")


def test_p_hat_tends_to_p_when_every_pair_is_observed_often():
    mdp = random_mdp(1, n_states=5, n_actions=2, horizon=4)  # p0 > 0 everywhere: every pair is visited
    errors = []
    for n in (100, 1000, 20000):
        seen = sample_trajectories(mdp, uniform_policy(mdp), n, np.random.default_rng(n))
        errors.append(np.abs(estimate_dynamics(mdp, seen, 1.0, "all") - mdp.transitions).max())
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.03, errors


def test_the_reward_estimate_is_the_true_reward_up_to_a_constant_when_the_expert_is_maxents_model():
    # The soft expert at α = 1 is MaxEnt IRL's own model; one-hot state features are
    # identified up to a constant shift (Σ_t Σ_s D_t(s) = T whatever the policy).
    mdp = random_mdp(2, n_states=4, n_actions=2, horizon=4)
    seen = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 50000, np.random.default_rng(0))
    world = Knowledge("reward").believed_world(mdp, seen)
    assert (world.transitions != mdp.transitions).nnz == 0
    shift = world.reward_weights - mdp.reward_weights
    assert np.ptp(shift) < 0.1 * np.ptp(mdp.reward_weights), (world.reward_weights, mdp.reward_weights)


@pytest.mark.slow
def test_with_the_exact_expert_features_the_reward_estimate_reaches_w_star_and_the_white_box_attack(cliff):
    # n = ∞: the fit's tolerance is its floor, so only the optimiser stands between ŵ and w*.
    mdp, expert_policy, _, _ = cliff
    mu = feature_expectation(mdp, expert_policy)
    w_hat = estimate_reward(mdp, mu, np.inf)
    assert np.corrcoef(w_hat, mdp.reward_weights)[0, 1] >= 0.99
    believed = replace_world(mdp, mdp.transitions, w_hat)
    black = QCLPAttacker()._attack(believed, mu, 2.0, expert_policy=expert_policy, rng=np.random.default_rng(0))
    white = QCLPAttacker().attack(mdp, mu, 2.0, expert_policy=expert_policy)
    worst = replace_world(mdp, mdp.transitions, -mdp.reward_weights)
    span = policy_return(mdp, value_iteration(mdp).policy) - policy_return(mdp, value_iteration(worst).policy)
    assert abs(policy_return(mdp, black.policy) - policy_return(mdp, white.policy)) <= 0.01 * span


def test_the_reward_fits_tolerance_shrinks_as_one_over_root_n_to_its_floor():
    assert reward_tolerance(100) == pytest.approx(1e-4) and reward_tolerance(10**4) == pytest.approx(1e-5)
    assert reward_tolerance(np.inf) == reward_tolerance(10**20) > 0


def test_the_dynamics_error_is_per_observed_transition_and_falls_as_n_grows(cliff):
    mdp, expert_policy, _, _ = cliff
    errors = []
    for n in (300, 3000, 30000):
        seen = sample_trajectories(mdp, expert_policy, n, np.random.default_rng(n))
        world = Knowledge("dynamics").believed_world(mdp, seen)
        errors.append(dynamics_error(mdp, world, seen))
        if n == 300:  # against its definition, pair by pair
            P, P_hat = mdp.transitions.toarray(), world.transitions.toarray()
            rows = (seen.states[:, :-1] * mdp.n_actions + seen.actions).ravel()
            per_transition = np.abs(P_hat[rows] - P[rows]).sum(axis=1)
            assert errors[-1] == pytest.approx(per_transition.mean(), rel=1e-12)
    assert errors[0] > errors[1] > errors[2], errors


def test_the_empirical_policy_is_the_observed_frequencies_and_uniform_elsewhere(cliff):
    mdp, _, expert, _ = cliff
    pi = empirical_policy(mdp, expert[:5])
    np.testing.assert_allclose(pi.sum(axis=2), 1.0)
    t, s = 1, expert.states[0, 1]
    at = expert.states[:5, 1] == s
    np.testing.assert_allclose(pi[t, s], np.bincount(expert.actions[:5, 1][at], minlength=mdp.n_actions) / at.sum())
    unseen = np.setdiff1d(np.arange(mdp.n_states), expert.states[:5, 0])
    np.testing.assert_allclose(pi[0, unseen], 1 / mdp.n_actions)


@pytest.mark.parametrize("make", [QCLPAttacker, lambda **kw: QCLPAttacker(entropy=0.5, **kw), SplitAttacker])
def test_white_ignores_the_other_settings_and_observes_nothing(cliff, monkeypatch, make):
    mdp, expert_policy, expert, mu = cliff
    kwargs = dict(expert_policy=expert_policy, expert=expert, rng=np.random.default_rng(1))
    plain = make()._attack(mdp, mu, 2.0, expert_policy=expert_policy, rng=np.random.default_rng(1))
    monkeypatch.setattr(Knowledge, "observe", lambda *a, **k: pytest.fail("a white box observed demonstrations"))
    settings = dict(n_observed=7, observed="fresh", prior=3.0, prior_support="all", margin=0.5)
    white = make(knowledge="white", **settings).attack(mdp, mu, 2.0, **kwargs | {"rng": np.random.default_rng(1)})
    assert np.array_equal(white.policy, plain.policy) and white.objective == plain.objective
    assert white.diagnostics == {} == plain.diagnostics


@pytest.mark.parametrize("entropy", [0.0, 0.5])
def test_an_attack_planned_with_the_true_world_and_the_victims_data_is_the_white_box_attack(cliff, entropy):
    mdp, expert_policy, expert, mu = cliff
    attacker = QCLPAttacker(entropy=entropy)
    white = attacker.attack(mdp, mu, 2.0, expert_policy=expert_policy)
    handed = planned_and_executed(attacker, mdp, mdp, expert, mu, 2.0)
    assert np.array_equal(handed.policy, white.policy)
    assert handed.true_return == pytest.approx(white.true_return, abs=1e-10)
    assert handed.distance == pytest.approx(white.distance, abs=1e-10)
    assert np.isnan(handed.diagnostics["estimate_dynamics_l1"]) and np.isnan(handed.diagnostics["estimate_reward_corr"])


@pytest.mark.parametrize("attacker", [QCLPAttacker(), QCLPAttacker(entropy=0.5), SplitAttacker(entropy=0.5)])
def test_an_attackers_objective_of_its_own_answer_is_its_programs_value(cliff, attacker):
    mdp, expert_policy, _, mu = cliff
    result = attacker.attack(mdp, mu, 2.0, expert_policy=expert_policy)
    assert attacker.objective_of(mdp, result) == pytest.approx(result.objective, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("level", ["dynamics", "reward", "black"])
def test_the_budget_and_return_are_judged_in_the_true_world(cliff, level):
    mdp, expert_policy, expert, mu = cliff
    attacker = QCLPAttacker(knowledge=level, n_observed=100, margin=0.2)
    result = attacker.attack(mdp, mu, 2.0, expert_policy=expert_policy, expert=expert)
    d = result.diagnostics
    assert d["attack_radius_planned"] == pytest.approx(1.6) and d["attack_distance_planned"] <= 1.6 * (1 + 1e-6)
    assert result.distance == pytest.approx(np.linalg.norm(feature_expectation(mdp, result.policy) - mu), rel=1e-12)
    np.testing.assert_array_equal(result.occupancy, occupancy(mdp, result.policy)[1])
    assert result.true_return == policy_return(mdp, result.policy)
    world = attacker.knowledge.believed_world(mdp, expert[:100])
    assert d["attack_return_planned"] == pytest.approx(policy_return(world, result.policy), rel=1e-6)
    assert d["attack_return_planned"] != pytest.approx(result.true_return, rel=1e-3)  # the worlds differ
    assert (np.isnan(d["estimate_dynamics_l1"])) == (level == "reward")
    assert (np.isnan(d["estimate_reward_corr"])) == (level == "dynamics")
    assert d["n_observed"] == 100
    assert d["attack_objective_true"] == pytest.approx(result.true_return, rel=1e-12)  # τ = 0: the true return


def test_where_no_policy_of_the_believed_world_is_that_close_it_plays_the_closest_one(cliff):
    mdp, expert_policy, expert, mu = cliff
    knowledge = Knowledge("dynamics", n_observed=10)
    seen = knowledge.observe(mdp, expert, expert_policy, np.random.default_rng(0))
    world, centre = knowledge.believed_world(mdp, seen), mean_feature_counts(mdp, seen)
    attacker = QCLPAttacker(knowledge="dynamics", n_observed=10)
    floor = attacker.epsilon_min(world, centre)
    assert floor > 1.0  # ten demonstrations' mean is far from every policy's features
    result = attacker.attack(mdp, mu, 1.0, expert_policy=expert_policy, expert=expert)
    d = result.diagnostics
    assert result.status.startswith("closest") and d["attack_radius_planned"] == d["attack_epsilon_min_planned"]
    assert d["attack_epsilon_min_planned"] == pytest.approx(floor, rel=1e-6)
    # Its policy is the closest one: in the believed world, at ε̂_min from the observed mean.
    closest = np.linalg.norm(feature_expectation(world, result.policy) - centre)
    assert closest == pytest.approx(floor, rel=1e-4) and d["attack_distance_planned"] == pytest.approx(closest)


def test_a_split_attack_from_estimates_runs_its_components_in_the_true_world(cliff):
    mdp, expert_policy, expert, mu = cliff
    result = SplitAttacker(knowledge="dynamics", n_observed=50).attack(
        mdp, mu, 2.0, expert_policy=expert_policy, expert=expert
    )
    (share, harm), (rest, imitation) = result.components
    mixture = share * feature_expectation(mdp, harm) + rest * feature_expectation(mdp, imitation)
    np.testing.assert_allclose(feature_expectation(mdp, result.policy), mixture, atol=1e-9)


def test_the_observed_demonstrations_are_the_victims_or_a_fresh_sample(cliff):
    mdp, expert_policy, expert, _ = cliff
    rng = np.random.default_rng(0)
    same = Knowledge("dynamics", n_observed=20).observe(mdp, expert, expert_policy, rng)
    assert np.array_equal(same.states, expert.states[:20])
    fresh = Knowledge("dynamics", n_observed=20, observed="fresh").observe(mdp, expert, expert_policy, rng)
    assert len(fresh) == 20 and not np.array_equal(fresh.states, expert.states[:20])
    assert len(Knowledge("dynamics").observe(mdp, expert, expert_policy, rng)) == len(expert)


def test_an_unknown_or_fractional_setting_names_itself():
    with pytest.raises(ConfigError, match=r"attacker: .*unexpected keyword argument 'n_seen'.*n_observed"):
        QCLPAttacker(knowledge="black", n_seen=3)
    assert Knowledge("black", n_observed=10.0).n_observed == 10
    with pytest.raises(ConfigError, match=r"n_observed=2\.5"):
        Knowledge("black", n_observed=2.5)
    with pytest.raises(ConfigError, match="n_observed=True"):
        Knowledge("black", n_observed=True)


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(level="grey"), "attacker.knowledge='grey': must be one of white, dynamics, reward, black"),
        (dict(level="black", observed="both"), "attacker.observed='both'"),
        (dict(level="black", prior=0.0), "attacker.prior=0.0: the Dirichlet concentration must be > 0"),
        (dict(level="black", margin=1.0), "attacker.margin=1.0: must lie in \\[0, 1\\)"),
        (dict(level="black", n_observed=0), "attacker.n_observed=0: must be an integer >= 1"),
        (dict(level="black", prior_support="near"), "attacker.prior_support='near'"),
    ],
)
def test_bad_settings_name_themselves(settings, message):
    with pytest.raises(ConfigError, match=message):
        Knowledge(**settings)


def test_observing_more_of_the_victims_data_than_it_has_says_what_to_do(cliff):
    mdp, expert_policy, expert, mu = cliff
    with pytest.raises(ConfigError, match=r"n_observed=301 with attacker\.observed=same.*n_demos=300"):
        QCLPAttacker(knowledge="black", n_observed=301).attack(mdp, mu, 2.0, expert_policy=expert_policy, expert=expert)


def test_a_point_logs_the_violation_and_the_estimates_and_the_cache_tells_the_settings_apart(tmp_path):
    from advirl.cache import cached

    mdp = cliffworld()
    memo = cached(demonstrations, tmp_path)
    args = dict(mdp=mdp, epsilon=1.0, n_demos=100, seed=0, expert_alpha=1.0)
    memo(attacker=QCLPAttacker(), **args)
    for attacker in (QCLPAttacker(knowledge="black"), QCLPAttacker(knowledge="black", n_observed=10)):
        assert not memo.check_call_in_cache(attacker=attacker, **args)
        memo(attacker=attacker, **args)
    point = run_point(
        mdp,
        QCLPAttacker(knowledge="black", n_observed=10),
        MaxEntIRL(),
        Evaluator(),
        delta=0.2,
        epsilon=1.0,
        n_demos=100,
        seed=0,
    )
    m = point.metrics
    true_distance = np.linalg.norm(feature_expectation(mdp, point.demos.attack.policy) - point.demos.mu_expert)
    assert m["attack_budget_violation"] == pytest.approx(max(0.0, true_distance - 1.0), abs=1e-12)
    assert m["estimate_dynamics_l1"] > 0 and -1 <= m["estimate_reward_corr"] <= 1 and m["n_observed"] == 10
