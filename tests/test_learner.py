import numpy as np
import pytest

from advirl.attackers import QCLPAttacker, RandomAttacker
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.defences import LikelihoodFilter, NoDefence
from advirl.envs import cliffworld, fourrooms
from advirl.errors import LearnerDivergedError
from advirl.evaluation import Evaluator, deploy
from advirl.experiment import _mixture, demonstrations, prefitted, run_point, single_threaded_blas, streams
from advirl.learners import MaxEntIRL, PrefittedLearner
from advirl.mdp import TabularMDP
from advirl.planning import (
    feature_expectation,
    occupancy,
    policy_return,
    soft_model,
    soft_value_iteration,
    value_iteration,
)
from tests.conftest import random_mdp


@pytest.mark.parametrize("l2", [0.0, 0.3])
def test_gradient_matches_central_differences(l2):
    mdp = random_mdp(11, n_states=5, n_actions=3, horizon=4, n_features=3, discount=0.9)
    mu_hat = feature_expectation(mdp, soft_value_iteration(mdp).policy) + 0.05
    learner = MaxEntIRL(l2=l2)
    w = np.random.default_rng(0).normal(size=3)

    def objective(w):
        model = soft_model(mdp, w)
        return learner._objective(mu_hat, (model.log_partition, model.features), w)

    _, grad = objective(w)
    h = 1e-6
    numeric = [(objective(w + h * e)[0] - objective(w - h * e)[0]) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)


def test_log_partition_is_the_soft_value_and_its_gradient_the_features():
    mdp = random_mdp(3, n_features=2)
    w = np.array([0.3, -0.7])
    model = soft_model(mdp, w)
    h = 1e-6
    numeric = [
        (soft_model(mdp, w + h * e).log_partition - soft_model(mdp, w - h * e).log_partition) / (2 * h)
        for e in np.eye(2)
    ]
    np.testing.assert_allclose(model.features, numeric, rtol=1e-6)


@pytest.mark.parametrize("make", [cliffworld, lambda: random_mdp(2), lambda: random_mdp(5, n_features=4, discount=0.9)])
def test_recovers_the_soft_expert_from_exact_features(make):
    mdp = make()
    expert = soft_value_iteration(mdp).policy
    res = MaxEntIRL(tol=1e-7, max_iter=5000).fit(mdp, feature_expectation(mdp, expert))
    assert res.converged and res.gap <= 1e-7
    # A feature gap of 1e-7 pins the policy to 1e-3 wherever the state has mass >= 1e-4;
    # below that the features barely depend on the policy at all.
    D, _ = occupancy(mdp, expert)
    reach = D >= 1e-4
    assert np.abs(res.policy[reach] - expert[reach]).max() <= 1e-3


def test_learner_never_sees_the_true_reward():
    mdp = cliffworld()
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    scrambled = TabularMDP(mdp.transitions, mdp.initial, mdp.horizon, mdp.features, -mdp.reward_weights * 7)
    np.testing.assert_array_equal(MaxEntIRL().fit(mdp, mu).weights, MaxEntIRL().fit(scrambled, mu).weights)


def test_deployed_policy_is_near_optimal_on_sampled_expert_data():
    mdp = cliffworld()
    expert = soft_value_iteration(mdp).policy
    mu = mean_feature_counts(mdp, sample_trajectories(mdp, expert, 1000, np.random.default_rng(0)))
    res = MaxEntIRL().fit(mdp, mu)
    optimal = policy_return(mdp, value_iteration(mdp).policy)
    deployed = policy_return(mdp, deploy(mdp, res.reward))
    assert res.converged
    assert deployed >= optimal - 0.03 * abs(optimal)


def _assert_theorem1(result, mdp):
    m = result.metrics
    assert result.learned.converged
    # |μ(ŵ)·w* − μ̂·w*| ≤ ‖w*‖_1 ‖μ(ŵ) − μ̂‖_∞: the tolerance the learner's gap implies.
    bound = np.abs(mdp.reward_weights).sum() * m["learner_gap"]
    assert abs(m["return_relearned"] - m["theorem1_prediction"]) <= bound + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_theorem1_on_random_mdps(seed):
    mdp = random_mdp(20 + seed, n_states=5, n_actions=3, horizon=4)
    res = run_point(
        mdp, QCLPAttacker(), MaxEntIRL(tol=1e-4), Evaluator(n_eval=10), delta=0.3, epsilon=0.5, n_demos=200, seed=seed
    )
    _assert_theorem1(res, mdp)


@pytest.mark.parametrize("make, epsilon", [(cliffworld, 1.0), (fourrooms, 5.0)])
def test_theorem1_on_both_worlds(make, epsilon):
    mdp = make()
    res = run_point(
        mdp, QCLPAttacker(), MaxEntIRL(), Evaluator(n_eval=100), delta=0.25, epsilon=epsilon, n_demos=300, seed=1
    )
    _assert_theorem1(res, mdp)


def test_both_optimisers_agree():
    mdp = random_mdp(8, n_features=3)
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    a = MaxEntIRL(tol=1e-5).fit(mdp, mu)
    b = MaxEntIRL(optimizer="gradient", lr=0.05, tol=1e-5, max_iter=20000).fit(mdp, mu)
    assert a.converged and b.converged
    np.testing.assert_allclose(a.policy, b.policy, atol=1e-4)
    assert b.trace[-1] >= b.trace[0]


def _expert_features(mdp, n, seed):
    policy = soft_value_iteration(mdp).policy
    return mean_feature_counts(mdp, sample_trajectories(mdp, policy, n, streams(seed)["expert"]))


@pytest.mark.parametrize("make", [cliffworld, fourrooms])
def test_the_preconditioned_start_reaches_the_plain_starts_optimum(make):
    mdp = make()
    mu = _expert_features(mdp, 300, 0)
    tight = dict(tol=1e-7, max_iter=5000)
    plain = MaxEntIRL(precondition=False, **tight).fit(mdp, mu)
    pre = MaxEntIRL(**tight).fit(mdp, mu)
    assert plain.converged and pre.converged
    # One-hot features: the return is w*·μ(π), and both μ lie within tol of μ̂ where free.
    free = np.abs(pre.weights) < 50 - 1e-6
    assert np.abs(feature_expectation(mdp, pre.policy) - mu)[free].max() <= 1e-7
    gap = abs(policy_return(mdp, pre.policy) - policy_return(mdp, plain.policy))
    assert gap <= 2e-7 * np.abs(mdp.reward).sum() + 1e-9
    # A state the data never visit starts at -B and stays there: its gradient is -μ_s <= 0.
    unseen = mu == 0
    assert unseen.any()
    np.testing.assert_allclose(pre.weights[unseen], -50.0, rtol=0, atol=1e-12)


def test_a_fit_that_lbfgsb_stalls_on_restarts_and_meets_the_stopping_rule():
    # CliffWorld, seed 1, 300 demonstrations: setulb stops early (no decrease in f to
    # machine precision) with the projected gradient still above tol.
    mdp = cliffworld()
    with single_threaded_blas():
        fit = MaxEntIRL().fit(mdp, _expert_features(mdp, 300, 1))
    assert fit.converged and fit.iterations < 1000


@pytest.mark.parametrize("optimizer", ["lbfgs", "gradient"])
def test_iterations_count_the_steps_taken(optimizer):
    mdp = cliffworld()
    # At μ̂ = μ(0) the starting point is optimal: no step is taken.
    at_start = MaxEntIRL(optimizer=optimizer).fit(mdp, soft_model(mdp, np.zeros(mdp.n_features)).features)
    assert at_start.converged and at_start.iterations == 0
    # A run cut off by max_iter has taken exactly max_iter steps.
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    for cap in (1, 3):
        cut = MaxEntIRL(optimizer=optimizer, max_iter=cap, tol=1e-12).fit(mdp, mu)
        assert not cut.converged and cut.iterations == cap


def test_nan_from_a_huge_learning_rate_raises():
    mdp = cliffworld()
    mu = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    with pytest.raises(LearnerDivergedError, match=r"lower `learner\.lr`"):
        MaxEntIRL(optimizer="gradient", step="plain", lr=1e300, weight_bound=np.inf, max_iter=5).fit(mdp, mu)


def test_bad_learner_options_raise():
    with pytest.raises(ValueError, match="optimizer"):
        MaxEntIRL(optimizer="newton")
    with pytest.raises(ValueError, match=r"learner\.tol"):
        MaxEntIRL(tol=0)


def test_run_point_is_deterministic_and_the_attack_degrades_the_relearned_policy():
    mdp = cliffworld()
    kwargs = dict(epsilon=1.0, n_demos=1000, seed=0)
    parts = (mdp, QCLPAttacker(), MaxEntIRL(), Evaluator())
    clean = run_point(*parts, delta=0.0, **kwargs).metrics
    a = run_point(*parts, delta=0.1, **kwargs).metrics
    b = run_point(*parts, delta=0.1, **kwargs).metrics
    timing = {"learner_seconds", "attack_solve_time"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    assert a["return_relearned"] < clean["return_relearned"]
    assert a["return_deployed"] <= clean["return_deployed"]


def _mixture_inputs(mdp, deltas, seed=0):
    """The learner's input at each δ of one CliffWorld point (random attacker: no cvxpy)."""
    demos = demonstrations(mdp, RandomAttacker(), 2.5, 300, seed)
    return demos, np.stack([mean_feature_counts(mdp, _mixture(demos, d, seed)[0]) for d in deltas])


@pytest.mark.parametrize("optimizer", ["lbfgs", "gradient"])
@pytest.mark.parametrize("make", [cliffworld, lambda: random_mdp(4, n_features=3, discount=0.9)])
def test_fit_many_is_bit_for_bit_each_fit_alone(make, optimizer):
    mdp = make()
    learner = MaxEntIRL(optimizer=optimizer, max_iter=300)
    if mdp.name == "cliffworld":
        mu_hats = _mixture_inputs(mdp, [0, 0.1, 0.3, 0.5])[1]
    else:
        base = feature_expectation(mdp, soft_value_iteration(mdp).policy)
        mu_hats = base + np.random.default_rng(1).normal(scale=0.05, size=(4, 3))
    together = learner.fit_many(mdp, mu_hats)
    if optimizer == "lbfgs":  # the runs stop at different iterations: the batch shrinks on the way
        assert len({fit.iterations for fit in together}) > 1
    for mu_hat, fit in zip(mu_hats, together, strict=True):
        alone = learner.fit(mdp, mu_hat)
        assert np.array_equal(fit.weights, alone.weights) and np.array_equal(fit.policy, alone.policy)
        assert (fit.iterations, fit.gap, fit.converged, fit.trace) == (
            alone.iterations,
            alone.gap,
            alone.converged,
            alone.trace,
        )


def test_fit_many_raises_the_error_of_a_failing_fit_and_a_prefitted_learner_falls_back():
    mdp = random_mdp(2)
    good = feature_expectation(mdp, soft_value_iteration(mdp).policy)
    learner = MaxEntIRL(optimizer="gradient", step="plain", lr=1e12, weight_bound=1e300, max_iter=50)
    with pytest.raises(LearnerDivergedError):
        learner.fit_many(mdp, np.stack([good, good + 0.5]))
    with pytest.raises(ValueError, match="mu_hat"):
        MaxEntIRL().fit_many(mdp, good[None, :2])
    assert MaxEntIRL().fit_many(mdp, np.empty((0, mdp.n_features))) == []


def test_a_prefitted_learner_answers_its_batch_and_computes_the_rest():
    mdp = cliffworld()
    demos, mu_hats = _mixture_inputs(mdp, [0, 0.25])
    learner = MaxEntIRL()
    ahead = prefitted(mdp, learner, NoDefence(), [(demos, 0, 0), (demos, 0.25, 0)])
    assert isinstance(ahead, PrefittedLearner)
    first = ahead.fit(mdp, mu_hats[1])
    assert first is ahead.fit(mdp, mu_hats[1])  # from memory
    with single_threaded_blas():  # as prefitted fits, and every point runs: BLAS sums vary with threads
        assert np.array_equal(first.weights, learner.fit(mdp, mu_hats[1]).weights)
    other = mu_hats[1] * 0.999
    assert np.array_equal(ahead.fit(mdp, other).weights, learner.fit(mdp, other).weights)
    # A defence that needs fits on the way (or a block of one) leaves the learner as it is.
    assert prefitted(mdp, learner, LikelihoodFilter(), [(demos, 0, 0), (demos, 0.25, 0)]) is learner
    assert prefitted(mdp, learner, NoDefence(), [(demos, 0.25, 0)]) is learner


@pytest.mark.parametrize("n, bound, max_iter", [(30, 2.0, 60), (110, 2.0, 60), (150, 50.0, 10)])
def test_stepped_lbfgsb_makes_scipys_iterates_bit_for_bit(n, bound, max_iter):
    # A convex objective: with 20 and 73 coordinates at their bounds, and stopped by the iteration limit.
    from scipy.optimize import minimize

    from advirl.adapters.lbfgsb import lbfgsb_steps

    rng = np.random.default_rng(n)
    Q = rng.normal(size=(n, n))
    H = Q @ Q.T / n + np.diag(np.logspace(-3, 0, n))
    b = rng.normal(size=n) * 5

    def f(w):
        return float(0.5 * w @ H @ w - b @ w + np.exp(0.3 * w).sum()), H @ w - b + 0.3 * np.exp(0.3 * w)

    seen = []
    ref = minimize(
        f,
        np.zeros(n),
        jac=True,
        method="L-BFGS-B",
        bounds=[(-bound, bound)] * n,
        callback=seen.append,
        options=dict(maxiter=max_iter, maxfun=120, ftol=0.0, gtol=0.0, maxcor=20),
    )
    steps = lbfgsb_steps(np.zeros(n), np.full(n, -bound), np.full(n, bound), 20, max_iter, 120)
    iterates, evaluations, request = [], 0, next(steps)
    with pytest.raises(StopIteration) as done:
        while True:
            kind, x = request
            if kind == "evaluate":
                evaluations += 1
                request = steps.send(f(x))
            else:
                iterates.append(x)
                request = steps.send(None)
    x, iterations, converged = done.value.value
    assert np.array_equal(x, ref.x) and iterations == ref.nit and converged == ref.success
    assert (iterations == max_iter) == (max_iter == 10)
    assert evaluations == ref.nfev and len(iterates) == len(seen)
    assert all(np.array_equal(a, b) for a, b in zip(iterates, seen, strict=True))
