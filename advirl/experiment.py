"""One experiment point, from an environment to metrics, with no Hydra or MLflow involved.

    expert  = soft value iteration (α)      → N expert demonstrations → μ̂_E
    attack  = attacker(μ̂_E, ε)              → adversary policy → N adversary demonstrations
    mix     = (1−δ)N expert + δN adversary  → mixed demonstrations
    defence = defence(mixed)                → μ̂_defended (``none``: μ̂_mix)
    learner = MaxEnt IRL on μ̂_defended      → r̂ = φŵ
    deploy  = value iteration on r̂          → scored under the true reward

Randomness: one integer seed; ``SeedSequence(seed).spawn(5)`` gives independent streams
for the expert data, the adversary (its data and any random objective), the mixing, the
evaluation and the defence (a new stream last: the first four are those of
``spawn(4)``, so adding it changed no earlier result). The expert data and the attack
depend on ``(world, seed, ε, attacker, N, α)`` but not on ``δ``; :func:`demonstrations`
computes them so a caller may cache it. An attacker that aims at the learner
(:attr:`~advirl.attackers.base.Attacker.depends_on_delta`) also depends on ``δ``, the
learner and the deployment, which it is handed as a :class:`~advirl.attackers.result.Victim`
(:func:`victim_of`).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import ThreadpoolController

from advirl.attackers import Attacker, AttackResult, Victim
from advirl.checks import check_point
from advirl.data import Trajectories, mean_feature_counts, mix, sample_trajectories, trajectory_returns
from advirl.defences import Defence, Defended, NoDefence, defence_metrics
from advirl.errors import ConfigError, LearnerDivergedError
from advirl.evaluation import Evaluator, normalised_score, thin_share
from advirl.learners import Learner, LearnerResult, PrefittedLearner
from advirl.mdp import TabularMDP
from advirl.planning import expected_visits, policy_return, soft_value_iteration


@functools.cache
def _blas_controller() -> ThreadpoolController:
    return ThreadpoolController()


def single_threaded_blas() -> contextlib.AbstractContextManager:
    """BLAS on one thread while a point is computed.

    A multi-threaded BLAS splits its sums differently with the thread count, and the
    learner amplifies last-bit differences (its stopping rule is a tolerance), so the same
    config would give other numbers in a joblib worker (one thread) than in the main
    process (all cores). One thread makes results identical everywhere, and at these
    sizes it is also the fastest.
    """
    return _blas_controller().limit(limits=1, user_api="blas")


STREAMS = ("expert", "adversary", "mixing", "evaluation", "defence")


def streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators for each stage, derived from one seed."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, children, strict=True)}


@dataclass(frozen=True)
class Demonstrations:
    """The δ-independent part of a point: the expert, its data, the attack and its data,
    and the expected visits ``Σ_t D_t(s)`` of the expert's and the adversary's policies
    (for the figures of every δ)."""

    expert_policy: np.ndarray
    expert: Trajectories
    mu_expert: np.ndarray
    attack: AttackResult
    adversary: Trajectories
    expert_visits: np.ndarray
    adversary_visits: np.ndarray


def demonstrations(
    mdp: TabularMDP,
    attacker: Attacker,
    epsilon: float,
    n_demos: int,
    seed: int,
    expert_alpha: float = 1.0,
    victim: Victim | None = None,
) -> Demonstrations:
    """Sample the expert's demonstrations, run the attack on their features, sample the
    adversary's; ``victim`` for an attacker that aims at the learner (:func:`victim_of`)."""
    with single_threaded_blas():
        return _demonstrations(mdp, attacker, epsilon, n_demos, seed, expert_alpha, victim)


def victim_of(attacker: Attacker, delta: float, learner: Learner, evaluator: Evaluator) -> Victim | None:
    """What ``attacker`` is told of the point it attacks: a :class:`~advirl.attackers.result.Victim`
    if it :attr:`~advirl.attackers.base.Attacker.depends_on_delta`, else ``None`` (its
    answer then serves every ``δ``)."""
    if not attacker.depends_on_delta:
        return None
    if evaluator.pessimistic:  # its plan of the deployment has no sample, so no visit counts
        raise ConfigError(
            f"attacker={attacker.name} aims at the deployment greedy or soft on r̂; it does not model "
            "evaluator.pessimistic=true, which depends on the sampled data's visits: set it false"
        )
    own = learner.learner if isinstance(learner, PrefittedLearner) else learner
    return Victim(float(delta), own, evaluator.deploy)


def _demonstrations(
    mdp: TabularMDP,
    attacker: Attacker,
    epsilon: float,
    n_demos: int,
    seed: int,
    expert_alpha: float,
    victim: Victim | None,
) -> Demonstrations:
    rngs = streams(seed)
    expert_policy = soft_value_iteration(mdp, alpha=expert_alpha).policy
    expert = sample_trajectories(mdp, expert_policy, n_demos, rngs["expert"])
    mu_expert = mean_feature_counts(mdp, expert)
    attack = attacker.attack(
        mdp, mu_expert, epsilon, expert_policy=expert_policy, expert=expert, rng=rngs["adversary"], victim=victim
    )
    adversary = attack.sample(mdp, n_demos, rngs["adversary"])
    visits = [expected_visits(mdp, policy) for policy in (expert_policy, attack.policy)]
    return Demonstrations(expert_policy, expert, mu_expert, attack, adversary, *visits)


@dataclass(frozen=True)
class PointResult:
    """Metrics of one point and the arrays behind them (for figures)."""

    mdp: TabularMDP
    metrics: dict[str, float]
    demos: Demonstrations
    mixed: Trajectories
    is_adversarial: np.ndarray
    defended: Defended
    deployed_policy: np.ndarray

    @property
    def learned(self) -> LearnerResult:
        return self.defended.learned


#: ``clean_return(defence)``: the deployed return at δ = 0 of the same seed with ``defence``.
CleanReturn = Callable[[Defence], float]


def run_point(
    mdp: TabularMDP,
    attacker: Attacker,
    learner: Learner,
    evaluator: Evaluator,
    *,
    delta: float,
    epsilon: float,
    n_demos: int,
    seed: int,
    expert_alpha: float = 1.0,
    defence: Defence | None = None,
    demos: Demonstrations | None = None,
    clean_return: CleanReturn | None = None,
) -> PointResult:
    """Run one experiment point; ``demos`` may be passed in from a cache of :func:`demonstrations`,
    and ``clean_return`` from a cache of :func:`clean_return`."""
    check_point(delta, epsilon, n_demos, expert_alpha, seed)
    defence = defence if defence is not None else NoDefence()
    if demos is None:
        victim = victim_of(attacker, delta, learner, evaluator)
        demos = demonstrations(mdp, attacker, epsilon, n_demos, seed, expert_alpha, victim)
    with single_threaded_blas():
        point = _learn_and_evaluate(mdp, learner, evaluator, defence, demos, delta, seed)
        cost = 0.0
        if not isinstance(defence, NoDefence):
            clean = clean_return or functools.partial(_clean_return, mdp, learner, evaluator, demos.expert, seed)
            # At δ = 0 the point is its own clean reference (the same data and streams).
            defended = point.metrics["return_deployed"] if delta == 0 else clean(defence)
            cost = defended - clean(NoDefence())
    point.metrics["defence_clean_cost"] = cost
    return point


def clean_return(
    mdp: TabularMDP, learner: Learner, evaluator: Evaluator, expert: Trajectories, seed: int, defence: Defence
) -> float:
    """``return_deployed`` at δ = 0 (the expert's data only) with ``defence``: the reference
    of ``defence_clean_cost = clean_return(defence) − clean_return(none)``."""
    with single_threaded_blas():
        return _clean_return(mdp, learner, evaluator, expert, seed, defence)


def _clean_return(
    mdp: TabularMDP, learner: Learner, evaluator: Evaluator, expert: Trajectories, seed: int, defence: Defence
) -> float:
    rngs = streams(seed)
    defended = defence.defend(mdp, expert, learner, rngs["defence"])
    return _deployed(mdp, evaluator, defended, expert, rngs["evaluation"])[1]["return_deployed"]


def _deployed(
    mdp: TabularMDP, evaluator: Evaluator, defended: Defended, demos: Trajectories, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, float]]:
    """The deployed policy and its metrics; ``demos`` went into the defence (the learner
    was given those it kept)."""
    thin = evaluator.thin(mdp, demos if defended.kept is None else demos[defended.kept])
    own = defended.deployed_policy if defended.deployed_policy is not None else defended.learned.deployed
    if own is None:
        own, metrics = evaluator.evaluate(mdp, defended.learned.reward, rng, thin)
    else:
        metrics = evaluator.score(mdp, own, rng)
    return own, metrics | {"deployed_thin_share": thin_share(mdp, own, thin)}


def prefitted(
    mdp: TabularMDP, learner: Learner, defence: Defence, points: Sequence[tuple[Demonstrations, float, int]]
) -> Learner:
    """``learner`` with the fits that the points ``(δ-free part, δ, seed)`` (all else
    equal) will ask for done ahead in one batch, when the learner batches its fits and
    ``defence`` finds its input without fitting; else, or if any of those fits fails (that
    point then fails on its own), ``learner`` itself."""
    if not learner.batches:
        return learner
    inputs = [
        defence.learner_input(mdp, _mixture(demos, delta, seed)[0], streams(seed)["defence"])
        for demos, delta, seed in points
    ]
    if len(inputs) < 2 or any(found is None for found in inputs):
        return learner
    try:
        with single_threaded_blas():
            return PrefittedLearner(learner, mdp, np.stack([found[0] for found in inputs if found is not None]))
    except LearnerDivergedError:
        return learner


def _mixture(demos: Demonstrations, delta: float, seed: int) -> tuple[Trajectories, np.ndarray]:
    return mix(demos.expert, demos.adversary, delta, streams(seed)["mixing"])


def _learn_and_evaluate(
    mdp: TabularMDP,
    learner: Learner,
    evaluator: Evaluator,
    defence: Defence,
    demos: Demonstrations,
    delta: float,
    seed: int,
) -> PointResult:
    rngs = streams(seed)
    mixed, is_adv = _mixture(demos, delta, seed)
    mu_expert = demos.mu_expert
    mu_mix = mean_feature_counts(mdp, mixed)
    defended = defence.defend(mdp, mixed, learner, rngs["defence"])
    learned = defended.learned
    deployed, metrics = _deployed(mdp, evaluator, defended, mixed, rngs["evaluation"])

    # Theorem 1: the relearned soft policy's return is w*ᵀμ̂ for the estimate μ̂ it was fitted
    # to, when μ̂ is achievable. Without a defence μ̂ = μ̂_mix, and w*ᵀμ̂_mix is the mix's
    # empirical return (1−δ')·V̂_E + δ'·V̂_adv, with δ' = k/N the realised fraction. NaN for a
    # learner whose relearned features need not match μ̂ (Learner.matches_features).
    prediction = float(mdp.reward_weights @ defended.estimate) if learner.matches_features else float("nan")
    relearned = defended.relearned_return
    norm = demos.attack.norm
    metrics |= {
        "return_expert": policy_return(mdp, demos.expert_policy),
        "return_expert_empirical": float(trajectory_returns(mdp, demos.expert).mean()),
        "return_adversary": demos.attack.true_return,
        "return_relearned": relearned,
        "score_relearned": normalised_score(relearned, metrics["return_optimal"], metrics["return_uniform"]),
        "theorem1_prediction": prediction,
        "theorem1_error": relearned - prediction,
        "delta_realised": float(is_adv.mean()),
        "feature_distance_adversary": float(
            np.linalg.norm(mean_feature_counts(mdp, demos.adversary) - mu_expert, ord=norm)
        ),
        "feature_distance_mix": float(np.linalg.norm(mu_mix - mu_expert, ord=norm)),
        "feature_distance_defended": float(np.linalg.norm(defended.estimate - mu_expert, ord=norm)),
        "attack_distance": demos.attack.distance,
        "attack_budget_violation": max(0.0, demos.attack.distance - demos.attack.epsilon),
        "attack_objective": demos.attack.objective,
        "attack_solve_time": demos.attack.solve_time,
        "learner_iterations": float(learned.iterations),
        "learner_gap": learned.gap,
        "learner_converged": float(learned.converged),
        "learner_seconds": learned.seconds,
    }
    metrics |= {f"learner_{key}": value for key, value in learned.metrics.items()}
    metrics |= {f"return_{name}": policy_return(mdp, policy) for name, policy in learned.also.items()}
    metrics |= demos.attack.diagnostics  # an adversary planning from estimates: its plan and its errors
    metrics |= defence_metrics(mdp, defended, is_adv)
    return PointResult(mdp, metrics, demos, mixed, is_adv, defended, deployed)
