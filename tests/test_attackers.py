import itertools

import numpy as np
import pytest

from advirl.attackers import NoAttacker, QCLPAttacker, RandomAttacker, SplitAttacker
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy
from advirl.data import mean_feature_counts, sample_trajectories, trajectory_returns
from advirl.envs import cliffworld, fourrooms
from advirl.envs.gridworld import gridworld
from advirl.errors import InfeasibleBudgetError, SolverError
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
    expert = soft_value_iteration(mdp).policy
    mu = mean_feature_counts(mdp, sample_trajectories(mdp, expert, 1000, np.random.default_rng(0)))
    return mdp, expert, mu


def _flow_residual(mdp, x):
    D = x.sum(axis=2)
    inflow = np.einsum("tsa,sap->tp", x[:-1], mdp.dense_transitions())
    return max(np.abs(D[0] - mdp.initial).max(), np.abs(D[1:] - inflow).max())


def test_polytope_contains_every_policy_occupancy(small_mdp):
    poly = FlowPolytope(small_mdp)
    pi = soft_value_iteration(small_mdp).policy
    x = poly.from_full(occupancy(small_mdp, pi)[1])
    np.testing.assert_allclose(poly.A @ x, poly.b, atol=1e-12)
    np.testing.assert_allclose(poly.F @ x, feature_expectation(small_mdp, pi), atol=1e-12)
    assert poly.cost @ x == pytest.approx(policy_return(small_mdp, pi))


def test_pruning_keeps_only_reachable_pairs():
    mdp = cliffworld()
    mask = mdp.reachable()
    assert mask[0].sum() == 1 and mask[0, 0]
    D, _ = occupancy(mdp, uniform_policy(mdp))
    assert np.all((D > 0) == mask)  # the uniform policy visits exactly what is reachable


@pytest.mark.parametrize(
    "attacker",
    [
        QCLPAttacker(),
        RandomAttacker(),
        RandomAttacker(method="conic"),
        RandomAttacker(mode="random_objective"),
        QCLPAttacker(norm="inf"),
        QCLPAttacker(method="support"),
    ],
)
@pytest.mark.parametrize("epsilon", [0.5, 2.0])
def test_attack_is_feasible_and_extracted_policy_reproduces_x(cliff, attacker, epsilon):
    mdp, expert, mu = cliff
    res = attacker.attack(mdp, mu, epsilon, expert_policy=expert, rng=np.random.default_rng(1))
    x = res.occupancy
    assert x.min() >= -1e-8
    assert _flow_residual(mdp, x) <= 1e-6
    assert res.distance <= epsilon + 1e-6
    _, x_pi = occupancy(mdp, res.policy)
    visited = x.sum(axis=2) > 1e-6
    np.testing.assert_allclose(x_pi[visited], x[visited], atol=1e-6)
    np.testing.assert_allclose(res.policy.sum(axis=2), 1.0)


def test_qclp_is_below_expert_and_non_increasing_in_epsilon(cliff):
    mdp, expert, mu = cliff
    attacker = QCLPAttacker()
    values = [attacker.attack(mdp, mu, eps).objective for eps in [0.1, 0.5, 1.0, 2.5, 5.0, 10.0]]
    assert values[0] <= policy_return(mdp, expert) + 1e-6
    assert all(b <= a + 1e-7 for a, b in itertools.pairwise(values))
    assert values[-1] < values[0] - 10


@pytest.mark.parametrize("norm", [1, 2, "inf"])
def test_large_epsilon_reaches_the_worst_policy(cliff, norm):
    mdp, _, mu = cliff
    worst = value_iteration(mdp, -mdp.reward)  # maximise −r
    worst_value = -(mdp.initial @ worst.values[0])
    eps = np.linalg.norm(feature_expectation(mdp, worst.policy) - mu, ord=float(norm)) + 1e-3
    res = QCLPAttacker(norm=norm).attack(mdp, mu, eps)
    assert res.objective == pytest.approx(worst_value, abs=1e-5)
    assert res.true_return == pytest.approx(worst_value, abs=1e-5)


def _expert_data(mdp):
    expert = soft_value_iteration(mdp).policy
    return expert, mean_feature_counts(mdp, sample_trajectories(mdp, expert, 1000, np.random.default_rng(0)))


# Tight interior-point tolerances, so that the conic reference is accurate to ~1e-9.
TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


@pytest.mark.parametrize("discount", [1.0, 0.9])
@pytest.mark.parametrize("epsilon", [0.5, 1.0, 3.0])
def test_max_entropy_dual_agrees_with_the_conic_program(discount, epsilon):
    # The conic program states the objective directly: the undiscounted causal entropy
    # (rel_entr of x against its state sums) with discounted features in the constraint.
    mdp = cliffworld(discount=discount)
    _, mu = _expert_data(mdp)
    dual = RandomAttacker(method="dual").attack(mdp, mu, epsilon)
    conic = RandomAttacker(method="conic", solver_options=TIGHT).attack(mdp, mu, epsilon)
    assert dual.objective == pytest.approx(conic.objective, rel=1e-6)
    # Equal occupancies everywhere; equal policies where the state carries real mass (on
    # rarely visited states the flat entropy leaves the interior-point policy ~1e-4 off).
    np.testing.assert_allclose(dual.occupancy, conic.occupancy, atol=1e-6)
    reached = occupancy(mdp, conic.policy)[0] > 1e-2
    np.testing.assert_allclose(dual.policy[reached], conic.policy[reached], atol=1e-5)
    # The reported objective is the causal entropy of the policy handed back.
    assert dual.objective == pytest.approx(_causal_entropy(mdp, dual.policy), rel=1e-9)


def _causal_entropy(mdp, policy):
    """``−Σ_t Σ_{s,a} x_t(s,a) log π_t(a|s)``, undiscounted, from a dense forward pass."""
    D = np.zeros((mdp.horizon, mdp.n_states))
    D[0] = mdp.initial
    for t in range(mdp.horizon - 1):
        D[t + 1] = np.einsum("s,sa,sap->p", D[t], policy[t], mdp.dense_transitions())
    logs = np.log(np.where(policy > 0, policy, 1.0))
    return float(-np.einsum("ts,tsa,tsa->", D, policy, logs))


# The dual answers y = 0 exactly; the interior-point solver stops at a 1e-8 objective gap,
# and the entropy is flat (quadratic) at its maximum, so its policy is only ~1e-4 accurate.
@pytest.mark.parametrize("discount", [1.0, 0.9])
@pytest.mark.parametrize("method, atol", [("dual", 1e-12), ("conic", 1e-3)])
def test_max_entropy_returns_uniform_when_the_ball_holds_it(discount, method, atol):
    mdp = cliffworld(discount=discount)
    _, mu = _expert_data(mdp)
    uniform = uniform_policy(mdp)
    eps = np.linalg.norm(feature_expectation(mdp, uniform) - mu) + 0.01
    res = RandomAttacker(method=method).attack(mdp, mu, eps)
    D, _ = occupancy(mdp, uniform)
    # Where the state has real mass the policy is determined by x; tiny masses carry solver noise.
    np.testing.assert_allclose(res.policy[D > 1e-3], uniform[D > 1e-3], atol=atol)
    # The objective is the undiscounted causal entropy: T·log(A) for the uniform policy, whatever γ.
    assert res.objective == pytest.approx(mdp.horizon * np.log(mdp.n_actions), abs=1e-5)


@pytest.mark.parametrize(
    "attacker",
    [
        QCLPAttacker(),
        RandomAttacker(),
        RandomAttacker(method="dual"),
        RandomAttacker(method="conic"),
        RandomAttacker(mode="random_objective"),
        QCLPAttacker(norm=1),
        QCLPAttacker(entropy=1.0),
        QCLPAttacker(entropy=1.0, method="conic"),
        QCLPAttacker(method="support"),
    ],
    ids=repr,
)
@pytest.mark.parametrize("epsilon", [1e-3, 0.0])
def test_every_attacker_reports_epsilon_min_below_it(cliff, attacker, epsilon):
    mdp, expert, mu = cliff
    eps_min = QCLPAttacker(norm=attacker.norm).epsilon_min(mdp, mu)
    with pytest.raises(InfeasibleBudgetError, match=r"is infeasible.*epsilon_min=") as info:
        attacker.attack(mdp, mu, epsilon, expert_policy=expert)
    assert info.value.epsilon_min == pytest.approx(eps_min, rel=1e-4)


@pytest.mark.parametrize(
    "attacker", [QCLPAttacker(), RandomAttacker(), RandomAttacker(method="conic"), NoAttacker()], ids=repr
)
def test_every_attacker_checks_mu_expert(cliff, attacker):
    mdp, expert, mu = cliff
    with pytest.raises(ValueError, match=rf"mu_expert: expected shape \({mdp.n_features},\), got \(3,\)"):
        attacker.attack(mdp, mu[:3], 1.0, expert_policy=expert)
    bad = mu.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="mu_expert: non-finite entry at k=4"):
        attacker.attack(mdp, bad, 1.0, expert_policy=expert)


def test_random_objective_differs_by_seed(cliff):
    mdp, _, mu = cliff
    attacker = RandomAttacker(mode="random_objective")
    a = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(1))
    b = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(2))
    c = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(1))
    assert not np.allclose(a.policy, b.policy)
    np.testing.assert_allclose(a.policy, c.policy)


def test_epsilon_below_epsilon_min_raises(cliff):
    mdp, _, mu = cliff
    attacker = QCLPAttacker()
    eps_min = attacker.epsilon_min(mdp, mu)
    assert eps_min > 0  # empirical features of a stochastic world lie outside the polytope
    with pytest.raises(InfeasibleBudgetError, match=r"epsilon=0.001 is infeasible.*epsilon_min=") as info:
        attacker.attack(mdp, mu, 1e-3)
    assert info.value.epsilon_min == pytest.approx(eps_min, rel=1e-4)
    attacker.attack(mdp, mu, eps_min * 1.01)


def test_solver_failure_raises_naming_the_solver(cliff):
    mdp, _, mu = cliff
    starved = QCLPAttacker(solver_options={"max_iter": 1})
    with pytest.raises(SolverError, match=r"solver CLARABEL returned status"):
        starved.attack(mdp, mu, 1.0)


def test_no_attack_measures_the_expert_policy(cliff):
    mdp, expert, mu = cliff
    res = NoAttacker().attack(mdp, mu, 1.0, expert_policy=expert)
    # Distance and return checked against a sample of the policy it hands back.
    traj = sample_trajectories(mdp, res.policy, 20000, np.random.default_rng(5))
    returns = trajectory_returns(mdp, traj)
    assert abs(res.true_return - returns.mean()) <= 4 * returns.std(ddof=1) / np.sqrt(len(returns))
    sampled = np.linalg.norm(mean_feature_counts(mdp, traj) - mu)
    assert res.distance == pytest.approx(sampled, abs=0.1)
    assert res.distance < 0.5  # the expert's own features are close to its empirical ones
    with pytest.raises(ValueError, match="expert_policy"):
        NoAttacker().attack(mdp, mu, 1.0)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="norm"):
        QCLPAttacker(norm=3)
    with pytest.raises(ValueError, match="not installed"):
        QCLPAttacker(solver="NOPE")
    with pytest.raises(ValueError, match="mode"):
        RandomAttacker(mode="chaos")
    mdp = random_mdp(0)
    with pytest.raises(ValueError, match="epsilon"):
        QCLPAttacker().attack(mdp, np.zeros(mdp.n_features), -1.0)


def test_policy_from_occupancy_is_uniform_on_empty_states():
    x = np.zeros((2, 3, 4))
    x[0, 1] = [1, 0, 1, 2]
    pi = policy_from_occupancy(x)
    np.testing.assert_allclose(pi[0, 1], [0.25, 0, 0.25, 0.5])
    np.testing.assert_allclose(pi[1, 2], 0.25)


# --- the entropy-regularised (adaptive) attacker and the budget-splitting attacker ---


@pytest.mark.parametrize("epsilon", [1.0, 5.0])
def test_entropy_attacker_is_bounded_by_the_qclp_and_the_baseline(cliff, epsilon):
    # Optimality of x_tau against x_0 (the QCLP) and x_inf (the max-entropy baseline) gives
    # return(x_0) <= return(x_tau) <= return(x_0) + tau*T*log(A)   (tau -> 0: the QCLP), and
    # H(x_inf) - H(x_tau) <= (return(x_inf) - return(x_0)) / tau   (tau -> inf: the baseline).
    mdp, _, mu = cliff
    qclp = QCLPAttacker().attack(mdp, mu, epsilon)
    baseline = RandomAttacker().attack(mdp, mu, epsilon)
    bonus = mdp.horizon * np.log(mdp.n_actions)
    for tau in [1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1e3]:
        res = QCLPAttacker(entropy=tau).attack(mdp, mu, epsilon)
        entropy = _causal_entropy(mdp, res.policy)
        assert res.distance <= epsilon * (1 + 1e-6)
        # (the dual is feasible to ~1e-7 relative, worth ~1e-5 of return at small tau)
        assert qclp.true_return - 1e-5 <= res.true_return <= qclp.true_return + tau * bonus + 1e-6
        assert res.true_return <= baseline.true_return + 1e-6
        assert baseline.objective - entropy <= (baseline.true_return - qclp.true_return) / tau + 1e-6
        assert res.objective == pytest.approx(res.true_return - tau * entropy, rel=1e-8, abs=1e-8)
    # The bounds squeeze: the return onto the QCLP's as tau -> 0, and the entropy onto the
    # baseline's (a strictly concave maximum, so the occupancy too) as tau -> inf.
    small = QCLPAttacker(entropy=1e-3).attack(mdp, mu, epsilon)
    assert small.true_return == pytest.approx(qclp.true_return, abs=1e-2)
    large = QCLPAttacker(entropy=1e4).attack(mdp, mu, epsilon)
    assert _causal_entropy(mdp, large.policy) == pytest.approx(baseline.objective, abs=1e-2)


@pytest.mark.parametrize("discount", [1.0, 0.9])
@pytest.mark.parametrize("tau", [0.1, 1.0])
def test_entropy_attacker_dual_agrees_with_the_conic_program(discount, tau):
    mdp = cliffworld(discount=discount)
    _, mu = _expert_data(mdp)
    dual = QCLPAttacker(entropy=tau).attack(mdp, mu, 1.0)
    # (Clarabel's tightest settings end "inaccurate" at small tau; its defaults stop at a 1e-8 gap.)
    conic = QCLPAttacker(entropy=tau, method="conic").attack(mdp, mu, 1.0)
    assert dual.objective == pytest.approx(conic.objective, rel=1e-6)
    np.testing.assert_allclose(dual.occupancy, conic.occupancy, atol=1e-4)
    assert _flow_residual(mdp, dual.occupancy) <= 1e-9


@pytest.mark.parametrize("harm_share", [0.25, 0.5, 1.0])
def test_split_attacker_mixes_the_expert_and_a_wider_qclp(cliff, harm_share):
    mdp, expert, mu = cliff
    res = SplitAttacker(harm_share=harm_share).attack(mdp, mu, 2.0, expert_policy=expert)
    (lam, harm), (rest, kept) = res.components
    assert (lam, rest) == pytest.approx((harm_share, 1 - harm_share)) and kept is expert
    # The mixture's features are the convex combination, and they stay within epsilon.
    mixed = lam * feature_expectation(mdp, harm) + rest * feature_expectation(mdp, expert)
    np.testing.assert_allclose(feature_expectation(mdp, res.policy), mixed, atol=1e-9)
    assert res.distance <= 2.0 * (1 + 1e-6)
    assert _flow_residual(mdp, res.occupancy) <= 1e-9
    # At least as harmless as the QCLP (it is a feasible point of the QCLP's program), equal at lambda = 1.
    qclp = QCLPAttacker().attack(mdp, mu, 2.0)
    assert res.true_return >= qclp.true_return - 1e-6
    if harm_share == 1.0:
        assert res.true_return == pytest.approx(qclp.true_return, abs=1e-6)
    # Its demonstrations are drawn from the components, round(lambda * n) of them harmful.
    demos = res.sample(mdp, 200, np.random.default_rng(0))
    assert len(demos) == 200
    harmful = sample_trajectories(mdp, harm, int(np.floor(lam * 200 + 0.5)), np.random.default_rng(0))
    np.testing.assert_array_equal(demos.states[: len(harmful)], harmful.states)


def test_split_and_entropy_attackers_reject_bad_settings(cliff):
    mdp, _, mu = cliff
    for bad in [0.0, 1.5, -0.1]:
        with pytest.raises(ValueError, match=r"attacker.harm_share: .* must lie in \(0, 1\]"):
            SplitAttacker(harm_share=bad)
    with pytest.raises(ValueError, match=r"attacker.entropy: .* >= 0"):
        QCLPAttacker(entropy=-1.0)
    with pytest.raises(ValueError, match=r"'dual' needs attacker\.entropy > 0"):
        QCLPAttacker(method="dual")
    with pytest.raises(ValueError, match="needs the expert's policy"):
        SplitAttacker().attack(mdp, mu, 1.0)
    with pytest.raises(InfeasibleBudgetError, match="is infeasible"):
        SplitAttacker().attack(mdp, mu, 1e-3, expert_policy=soft_value_iteration(mdp).policy)


def test_solver_options_of_one_attacker_do_not_leak_into_another(cliff):
    # Both attackers compile the same program; cvxpy warm-starts Clarabel with the settings
    # of the previous solve unless the program is its own.
    mdp, _, mu = cliff
    with pytest.raises(SolverError):
        QCLPAttacker(solver_options={"max_iter": 1}).attack(mdp, mu, 1.0)
    assert QCLPAttacker().attack(mdp, mu, 1.0).status == "optimal"


def test_lagrangian_bound_is_the_linear_program_over_the_polytope_and_below_the_optimum():
    # L(z) = min_{x in flow} (c + F^T z).x - z.mu - eps |z|: its minimum by value iteration
    # equals the LP's, and weak duality puts it below the QCLP's optimum for every z.
    import cvxpy as cp

    from advirl.attackers.support import lagrangian_bound

    mdp = random_mdp(3, n_states=7, n_actions=3, horizon=6, n_features=4, discount=0.9)
    _, mu = _expert_data(mdp)
    poly = FlowPolytope(mdp)
    epsilon = 0.3
    optimum = QCLPAttacker(method="conic", solver_options=TIGHT).attack(mdp, mu, epsilon).objective
    x = cp.Variable(poly.n_vars, nonneg=True)
    for z in np.random.default_rng(0).normal(size=(5, mdp.n_features)) * 3:
        lp = cp.Problem(cp.Minimize((poly.cost + poly.F.T @ z) @ x), [poly.A @ x == poly.b])
        lp.solve(solver="CLARABEL", **TIGHT)
        bound, columns = lagrangian_bound(mdp, poly, mu, epsilon, z, np.zeros(poly.n_vars, dtype=bool))
        assert bound == pytest.approx(lp.value - z @ mu - epsilon * np.linalg.norm(z), abs=1e-7)
        assert bound <= optimum + 1e-8
        # The priced columns hold a minimiser: the LP on them alone reaches the same minimum.
        on_columns = cp.Problem(lp.objective, [poly.A @ x == poly.b, x[np.flatnonzero(~columns)] == 0])
        on_columns.solve(solver="CLARABEL", **TIGHT)
        assert on_columns.value == pytest.approx(lp.value, abs=1e-7)


def test_near_greedy_columns_run_from_the_greedy_path_to_every_reachable_column():
    from advirl.attackers.support import _near_greedy

    mdp = random_mdp(5, n_states=8, n_actions=3, horizon=6, n_features=4, discount=0.9)
    poly = FlowPolytope(mdp)
    reward = np.random.default_rng(5).normal(size=mdp.n_states)
    plan = value_iteration(mdp, reward)
    greedy_path = poly.from_full(occupancy(mdp, plan.policy)[1]) > 0
    tied = poly.from_full(_near_greedy(mdp, plan.values, reward, 1e-12))
    assert np.all(tied[greedy_path])
    # Every action within the reward's whole range of the best: every reachable column.
    everything = _near_greedy(mdp, plan.values, reward, 2 * mdp.horizon * np.ptp(reward))
    assert np.all(poly.from_full(everything)) and everything.sum() == poly.n_vars


def test_near_greedy_pricing_at_most_doubles_the_support(monkeypatch):
    # A margin of 1 prices ~600 columns in around a support of 50 (a greedy path); the cut
    # keeps the new near-greedy columns to at most the support's own count.
    from advirl.attackers import support

    mdp = fourrooms()
    _, mu = _expert_data(mdp)
    poly = FlowPolytope(mdp)
    z = np.random.default_rng(2).normal(scale=0.1, size=mdp.n_features)  # no ties between actions
    path = poly.from_full(occupancy(mdp, value_iteration(mdp, -(mdp.reward + mdp.features @ z)).policy)[1]) > 0
    _, base = support.lagrangian_bound(mdp, poly, mu, 1.0, z, path)  # without the near-greedy columns
    objective = 1e4  # margin min(0.3 gap, 1e-4 |objective|) = 1
    _, capped = support.lagrangian_bound(mdp, poly, mu, 1.0, z, path, objective)
    monkeypatch.setattr(support, "MAX_GROWTH", np.inf)
    _, uncapped = support.lagrangian_bound(mdp, poly, mu, 1.0, z, path, objective)
    new = lambda priced: int((priced & ~path).sum())  # noqa: E731
    assert new(uncapped) > 2 * path.sum()  # the cut had work to do
    assert new(base) <= new(capped) <= new(base) + path.sum()
    assert np.all(capped <= uncapped) and np.all(base <= capped)


def test_support_method_certifies_four_rooms_at_the_smallest_thesis_budget():
    # epsilon = 1 fell back to the whole program (~12 s) before the near-greedy pricing.
    from advirl.attackers import support

    mdp = fourrooms()
    expert = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 1000, np.random.default_rng(1))
    mu = mean_feature_counts(mdp, expert)
    found = support.solve_on_support(mdp, FlowPolytope(mdp), mu, 1.0, "CLARABEL", {})
    assert found is not None
    assert found.lower_bound <= found.objective <= found.lower_bound + support.CERTIFIED_RTOL * abs(found.objective)
    assert np.linalg.norm(feature_expectation(mdp, found.policy) - mu) <= 1.0 * (1 + 1e-6)
    assert _flow_residual(mdp, found.occupancy) <= 1e-9


SMALL_ROOMS = """
#######
#S...B#
#.#.#.#
#...B.#
#.#..G#
#######
"""


@pytest.mark.parametrize(
    "world",
    [
        pytest.param(lambda: cliffworld(), id="cliffworld"),
        pytest.param(lambda: cliffworld(discount=0.9), id="cliffworld-0.9"),
        pytest.param(lambda: gridworld(SMALL_ROOMS, horizon=12, slip=0.1, name="rooms"), id="slippery-grid"),
        pytest.param(lambda: random_mdp(4, n_states=9, n_actions=3, horizon=8, n_features=5), id="random"),
    ],
)
@pytest.mark.parametrize("epsilon", [0.5, 2.5, 5.0])
def test_support_method_matches_the_whole_conic_program_conserves_flow_and_keeps_its_budget(world, epsilon):
    from advirl.attackers import support

    mdp = world()
    _, mu = _expert_data(mdp)
    whole = QCLPAttacker(method="conic", solver_options=TIGHT).attack(mdp, mu, epsilon)
    poly = FlowPolytope(mdp)
    found = support.solve_on_support(mdp, poly, mu, epsilon, "CLARABEL", {})
    assert found is not None  # certified, not the fallback
    # bound <= optimum <= the answer's return; the tight conic reference is the optimum to ~1e-9.
    slack = 1e-8 * max(1.0, abs(whole.objective))
    assert found.lower_bound <= whole.objective + slack and whole.objective <= found.objective + slack
    res = QCLPAttacker(method="support").attack(mdp, mu, epsilon)
    assert res.status == "certified"
    assert res.objective == pytest.approx(whole.objective, rel=1e-5, abs=1e-7)
    assert res.true_return == pytest.approx(res.objective, rel=1e-6, abs=1e-8)
    # Its features, from its occupancy by hand: within ε to the documented tolerance, as reported.
    discounts = mdp.discount ** np.arange(mdp.horizon)
    features = np.einsum("t,tsa,sd->d", discounts, res.occupancy, mdp.features)
    distance = np.linalg.norm(features - mu)
    assert distance <= epsilon * (1 + support.FEASIBILITY_RTOL)
    assert res.distance == pytest.approx(distance, rel=1e-12, abs=1e-12)
    assert _flow_residual(mdp, res.occupancy) <= 1e-9


def test_support_method_certifies_an_open_grid_beyond_the_reach_of_these_tests_references():
    # N = 24, T = 48: 58k variables, 2 rounds; the whole program takes ~9 s, so its bound is the check.
    from advirl.attackers import support
    from advirl.envs import open_grid

    mdp = open_grid(24, horizon=48)
    _, mu = _expert_data(mdp)
    poly = FlowPolytope(mdp)
    found = support.solve_on_support(mdp, poly, mu, 5.0, "CLARABEL", {})
    assert found is not None and found.rounds >= 2  # priced columns in at least once
    assert found.lower_bound <= found.objective <= found.lower_bound + support.CERTIFIED_RTOL * abs(found.objective)
    assert found.objective == pytest.approx(policy_return(mdp, found.policy), rel=1e-12)
    assert np.linalg.norm(feature_expectation(mdp, found.policy) - mu) <= 5.0 * (1 + 1e-6)
    assert _flow_residual(mdp, found.occupancy) <= 1e-9


def test_support_method_falls_back_to_the_whole_program_without_a_certificate(cliff, monkeypatch):
    from advirl.attackers import support

    mdp, _, mu = cliff
    monkeypatch.setattr(support, "MAX_ROUNDS", 0)
    assert support.solve_on_support(mdp, FlowPolytope(mdp), mu, 2.0, "CLARABEL", {}) is None
    fallback = QCLPAttacker(method="support").attack(mdp, mu, 2.0)
    whole = QCLPAttacker(method="conic").attack(mdp, mu, 2.0)
    assert fallback.status == whole.status == "optimal"
    assert fallback.objective == pytest.approx(whole.objective, rel=1e-9)
    np.testing.assert_allclose(fallback.occupancy, whole.occupancy, atol=1e-9)


def test_auto_method_solves_on_a_support_only_in_large_worlds():
    small, large = cliffworld(), fourrooms()
    assert not QCLPAttacker()._on_support(small) and QCLPAttacker()._on_support(large)
    assert QCLPAttacker(method="support")._on_support(small)
    assert not QCLPAttacker(method="conic")._on_support(large)
    assert not QCLPAttacker(norm=1)._on_support(large) and not QCLPAttacker(entropy=0.1)._on_support(large)
    for bad in [dict(entropy=1.0), dict(norm=1), dict(norm="inf")]:
        with pytest.raises(ValueError, match=r"attacker.method: 'support' needs attacker.entropy = 0 and norm=2"):
            QCLPAttacker(method="support", **bad)
