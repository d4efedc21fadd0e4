"""Deploying a learned reward and scoring it under the true reward."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from advirl.data import sample_trajectories, trajectory_returns
from advirl.mdp import TabularMDP
from advirl.planning import policy_return, soft_value_iteration, uniform_policy, value_iteration

DEPLOYMENTS = ("greedy", "soft")


def deploy(mdp: TabularMDP, reward: np.ndarray, how: str = "greedy") -> np.ndarray:
    """The policy put to work on ``r̂``: value iteration (``"greedy"``, ties to the lowest
    action) or soft value iteration at α = 1 (``"soft"``, the MaxEnt policy itself)."""
    if how == "greedy":
        return value_iteration(mdp, reward).policy
    if how == "soft":
        return soft_value_iteration(mdp, reward, alpha=1.0).policy
    raise ValueError(f"evaluator.deploy: must be one of {DEPLOYMENTS}, got {how!r}")


def normalised_score(value: float, optimal: float, baseline: float) -> float:
    """``(value − baseline) / (optimal − baseline)``: 1 is optimal, 0 is the uniform policy."""
    span = optimal - baseline
    return float((value - baseline) / span) if span != 0 else float("nan")


_REFERENCES: weakref.WeakKeyDictionary[TabularMDP, tuple[float, float]] = weakref.WeakKeyDictionary()


def reference_returns(mdp: TabularMDP) -> tuple[float, float]:
    """The true returns of the optimal and of the uniform policy, computed once per world."""
    found = _REFERENCES.get(mdp)
    if found is None:
        optimal = policy_return(mdp, value_iteration(mdp).policy)
        found = _REFERENCES[mdp] = (optimal, policy_return(mdp, uniform_policy(mdp)))
    return found


@dataclass(frozen=True)
class Evaluator:
    """Scores a deployed policy exactly (dynamic programming) and by Monte Carlo.

    Args:
        deploy: ``"greedy"`` (value iteration on ``r̂``, the default) or ``"soft"``.
        n_eval: Monte Carlo episodes.
    """

    deploy: str = "greedy"
    n_eval: int = 1000

    def __post_init__(self) -> None:
        if self.deploy not in DEPLOYMENTS:
            raise ValueError(f"evaluator.deploy: must be one of {DEPLOYMENTS}, got {self.deploy!r}")
        if self.n_eval < 1:
            raise ValueError(f"evaluator.n_eval: must be >= 1, got {self.n_eval}")

    def evaluate(
        self, mdp: TabularMDP, learned_reward: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, float]]:
        """Deploy on ``learned_reward``; return the policy and its true-return metrics."""
        policy = deploy(mdp, learned_reward, self.deploy)
        return policy, self.score(mdp, policy, rng)

    def score(self, mdp: TabularMDP, policy: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        """True-return metrics of a deployed ``policy``: exact, Monte Carlo, and the references."""
        episodes = trajectory_returns(mdp, sample_trajectories(mdp, policy, self.n_eval, rng))
        optimal, uniform = reference_returns(mdp)
        exact = policy_return(mdp, policy)
        return {
            "return_deployed": exact,
            "return_deployed_mc_mean": float(episodes.mean()),
            "return_deployed_mc_std": float(episodes.std(ddof=1)) if len(episodes) > 1 else 0.0,
            "return_optimal": optimal,
            "return_uniform": uniform,
            "score_deployed": normalised_score(exact, optimal, uniform),
        }
