"""One experiment point, from an environment to metrics, with no Hydra or MLflow involved.

    expert  = soft value iteration (α)      → N expert demonstrations → μ̂_E
    attack  = attacker(μ̂_E, ε)              → adversary policy → N adversary demonstrations
    mix     = (1−δ)N expert + δN adversary  → μ̂_mix
    learner = MaxEnt IRL on μ̂_mix           → r̂ = φŵ
    deploy  = value iteration on r̂          → scored under the true reward

Randomness: one integer seed; ``SeedSequence(seed).spawn(4)`` gives independent streams
for the expert data, the adversary (its data and any random objective), the mixing and
the evaluation. The expert data and the attack depend on ``(world, seed, ε, attacker,
N, α)`` but not on ``δ``; :func:`demonstrations` computes them so a caller may cache it.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from threadpoolctl import ThreadpoolController

from advirl.checks import check_point
from advirl.data import Trajectories, mean_feature_counts, mix, sample_trajectories, trajectory_returns
from advirl.evaluation import Evaluator, normalised_score
from advirl.learners import LearnerResult, MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import policy_return, soft_value_iteration

if TYPE_CHECKING:  # the attackers import cvxpy; a point only calls the one it is given
    from advirl.attackers import Attacker, AttackResult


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


STREAMS = ("expert", "adversary", "mixing", "evaluation")


def streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators for each stage, derived from one seed."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, children, strict=True)}


@dataclass(frozen=True)
class Demonstrations:
    """The δ-independent part of a point: the expert, its data, the attack and its data."""

    expert_policy: np.ndarray
    expert: Trajectories
    mu_expert: np.ndarray
    attack: AttackResult
    adversary: Trajectories


def demonstrations(
    mdp: TabularMDP, attacker: Attacker, epsilon: float, n_demos: int, seed: int, expert_alpha: float = 1.0
) -> Demonstrations:
    """Sample the expert's demonstrations, run the attack on their features, sample the adversary's."""
    with single_threaded_blas():
        return _demonstrations(mdp, attacker, epsilon, n_demos, seed, expert_alpha)


def _demonstrations(
    mdp: TabularMDP, attacker: Attacker, epsilon: float, n_demos: int, seed: int, expert_alpha: float
) -> Demonstrations:
    rngs = streams(seed)
    expert_policy = soft_value_iteration(mdp, alpha=expert_alpha).policy
    expert = sample_trajectories(mdp, expert_policy, n_demos, rngs["expert"])
    mu_expert = mean_feature_counts(mdp, expert)
    attack = attacker.attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rngs["adversary"])
    adversary = sample_trajectories(mdp, attack.policy, n_demos, rngs["adversary"])
    return Demonstrations(expert_policy, expert, mu_expert, attack, adversary)


@dataclass(frozen=True)
class PointResult:
    """Metrics of one point and the arrays behind them (for figures)."""

    mdp: TabularMDP
    metrics: dict[str, float]
    demos: Demonstrations
    mixed: Trajectories
    is_adversarial: np.ndarray
    learned: LearnerResult
    deployed_policy: np.ndarray


def run_point(
    mdp: TabularMDP,
    attacker: Attacker,
    learner: MaxEntIRL,
    evaluator: Evaluator,
    *,
    delta: float,
    epsilon: float,
    n_demos: int,
    seed: int,
    expert_alpha: float = 1.0,
    demos: Demonstrations | None = None,
) -> PointResult:
    """Run one experiment point; ``demos`` may be passed in from a cache of :func:`demonstrations`."""
    check_point(delta, epsilon, n_demos, expert_alpha, seed)
    if demos is None:
        demos = demonstrations(mdp, attacker, epsilon, n_demos, seed, expert_alpha)
    with single_threaded_blas():
        return _learn_and_evaluate(mdp, learner, evaluator, demos, delta, seed)


def _learn_and_evaluate(
    mdp: TabularMDP, learner: MaxEntIRL, evaluator: Evaluator, demos: Demonstrations, delta: float, seed: int
) -> PointResult:
    rngs = streams(seed)
    mixed, is_adv = mix(demos.expert, demos.adversary, delta, rngs["mixing"])
    mu_expert = demos.mu_expert
    mu_mix = mean_feature_counts(mdp, mixed)
    learned = learner.fit(mdp, mu_mix)
    deployed, metrics = evaluator.evaluate(mdp, learned.reward, rngs["evaluation"])

    # Theorem 1: the relearned soft policy's return is the mix's empirical return,
    # (1−δ')·V̂_E + δ'·V̂_adv with δ' = k/N the realised fraction and V̂ the empirical
    # mean return of each part of the mix.
    part_returns = trajectory_returns(mdp, mixed)
    share = is_adv.mean()
    v_expert = part_returns[~is_adv].mean() if share < 1 else 0.0
    v_adv = part_returns[is_adv].mean() if share > 0 else 0.0
    prediction = (1 - share) * v_expert + share * v_adv
    relearned = policy_return(mdp, learned.policy)
    norm = demos.attack.norm
    metrics |= {
        "return_expert": policy_return(mdp, demos.expert_policy),
        "return_expert_empirical": float(trajectory_returns(mdp, demos.expert).mean()),
        "return_adversary": demos.attack.true_return,
        "return_relearned": relearned,
        "score_relearned": normalised_score(relearned, metrics["return_optimal"], metrics["return_uniform"]),
        "theorem1_prediction": float(prediction),
        "theorem1_error": float(relearned - prediction),
        "delta_realised": float(share),
        "feature_distance_adversary": float(
            np.linalg.norm(mean_feature_counts(mdp, demos.adversary) - mu_expert, ord=norm)
        ),
        "feature_distance_mix": float(np.linalg.norm(mu_mix - mu_expert, ord=norm)),
        "attack_distance": demos.attack.distance,
        "attack_objective": demos.attack.objective,
        "attack_solve_time": demos.attack.solve_time,
        "learner_iterations": float(learned.iterations),
        "learner_gap": learned.gap,
        "learner_converged": float(learned.converged),
        "learner_seconds": learned.seconds,
    }
    return PointResult(mdp, metrics, demos, mixed, is_adv, learned, deployed)
