import numpy as np
import pytest

from advirl.attackers import NoAttacker, QCLPAttacker, RandomAttacker
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy, reachable
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld
from advirl.errors import InfeasibleBudgetError, SolverError
from advirl.planning import (feature_expectation, occupancy, policy_return, soft_value_iteration,
                             uniform_policy, value_iteration)
from tests.conftest import random_mdp


@pytest.fixture(scope="module")
def cliff():
    mdp = cliffworld()
    expert = soft_value_iteration(mdp).policy
    mu = mean_feature_counts(mdp, sample_trajectories(mdp, expert, 1000, np.random.default_rng(0)))
    return mdp, expert, mu


def _flow_residual(mdp, x):
    D = x.sum(axis=2)
    inflow = np.einsum("tsa,sap->tp", x[:-1], mdp.transitions)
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
    mask = reachable(mdp)
    assert mask[0].sum() == 1 and mask[0, 0]
    D, _ = occupancy(mdp, uniform_policy(mdp))
    assert np.all((D > 0) == mask)  # the uniform policy visits exactly what is reachable


@pytest.mark.parametrize("attacker", [QCLPAttacker(), RandomAttacker(), RandomAttacker(method="conic"),
                                      RandomAttacker(mode="random_objective"), QCLPAttacker(norm="inf")])
@pytest.mark.parametrize("epsilon", [0.5, 2.0])
def test_attack_is_feasible_and_extracted_policy_reproduces_x(cliff, attacker, epsilon):
    mdp, expert, mu = cliff
    res = attacker.attack(mdp, mu, epsilon, expert_policy=expert, rng=np.random.default_rng(1))
    x = res.occupancy
    assert x.min() >= -1e-8
    assert _flow_residual(mdp, x) <= 1e-6
    assert res.distance <= epsilon + 1e-6
    D_pi, x_pi = occupancy(mdp, res.policy)
    visited = x.sum(axis=2) > 1e-6
    np.testing.assert_allclose(x_pi[visited], x[visited], atol=1e-6)
    np.testing.assert_allclose(res.policy.sum(axis=2), 1.0)


def test_qclp_is_below_expert_and_non_increasing_in_epsilon(cliff):
    mdp, expert, mu = cliff
    attacker = QCLPAttacker()
    values = [attacker.attack(mdp, mu, eps).objective for eps in [0.1, 0.5, 1.0, 2.5, 5.0, 10.0]]
    assert values[0] <= policy_return(mdp, expert) + 1e-6
    assert all(b <= a + 1e-7 for a, b in zip(values, values[1:]))
    assert values[-1] < values[0] - 10


@pytest.mark.parametrize("norm", [1, 2, "inf"])
def test_large_epsilon_reaches_the_worst_policy(cliff, norm):
    mdp, expert, mu = cliff
    worst = value_iteration(mdp, -mdp.reward)  # maximise −r
    worst_value = -(mdp.initial @ worst.values[0])
    eps = np.linalg.norm(feature_expectation(mdp, worst.policy) - mu, ord=float(norm)) + 1e-3
    res = QCLPAttacker(norm=norm).attack(mdp, mu, eps)
    assert res.objective == pytest.approx(worst_value, abs=1e-5)
    assert res.true_return == pytest.approx(worst_value, abs=1e-5)


# The dual answers y = 0 exactly; the interior-point solver stops at a 1e-8 objective gap,
# and the entropy is flat (quadratic) at its maximum, so its policy is only ~1e-4 accurate.
@pytest.mark.parametrize("method, atol", [("dual", 1e-12), ("conic", 1e-3)])
def test_max_entropy_returns_uniform_when_the_ball_holds_it(cliff, method, atol):
    mdp, expert, mu = cliff
    uniform = uniform_policy(mdp)
    eps = np.linalg.norm(feature_expectation(mdp, uniform) - mu) + 0.01
    res = RandomAttacker(method=method).attack(mdp, mu, eps)
    D, _ = occupancy(mdp, uniform)
    # Where the state has real mass the policy is determined by x; tiny masses carry solver noise.
    np.testing.assert_allclose(res.policy[D > 1e-3], uniform[D > 1e-3], atol=atol)
    # The objective is the causal entropy: T·log(A) for the uniform policy.
    assert res.objective == pytest.approx(mdp.horizon * np.log(mdp.n_actions), abs=1e-5)


@pytest.mark.parametrize("epsilon", [0.5, 1.0, 3.0])
def test_max_entropy_dual_agrees_with_the_conic_program(cliff, epsilon):
    mdp, expert, mu = cliff
    dual = RandomAttacker(method="dual").attack(mdp, mu, epsilon)
    conic = RandomAttacker(method="conic").attack(mdp, mu, epsilon)
    assert dual.objective == pytest.approx(conic.objective, rel=1e-5)
    assert dual.true_return == pytest.approx(conic.true_return, abs=1e-3)


def test_random_objective_differs_by_seed(cliff):
    mdp, expert, mu = cliff
    attacker = RandomAttacker(mode="random_objective")
    a = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(1))
    b = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(2))
    c = attacker.attack(mdp, mu, 2.0, rng=np.random.default_rng(1))
    assert not np.allclose(a.policy, b.policy)
    np.testing.assert_allclose(a.policy, c.policy)


def test_epsilon_below_epsilon_min_raises(cliff):
    mdp, expert, mu = cliff
    attacker = QCLPAttacker()
    eps_min = attacker.epsilon_min(mdp, mu)
    assert eps_min > 0  # empirical features of a stochastic world lie outside the polytope
    with pytest.raises(InfeasibleBudgetError, match=r"epsilon=0.001 is infeasible.*epsilon_min=") as info:
        attacker.attack(mdp, mu, 1e-3)
    assert info.value.epsilon_min == pytest.approx(eps_min, rel=1e-4)
    attacker.attack(mdp, mu, eps_min * 1.01)


def test_solver_failure_raises_naming_the_solver(cliff):
    mdp, expert, mu = cliff
    starved = QCLPAttacker(solver_options={"max_iter": 1})
    with pytest.raises(SolverError, match=r"solver CLARABEL returned status"):
        starved.attack(mdp, mu, 1.0)


def test_no_attack_returns_the_expert(cliff):
    mdp, expert, mu = cliff
    res = NoAttacker().attack(mdp, mu, 1.0, expert_policy=expert)
    np.testing.assert_array_equal(res.policy, expert)
    assert res.true_return == pytest.approx(policy_return(mdp, expert))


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
