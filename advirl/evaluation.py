"""Deploying a learned reward and scoring it under the true reward.

The deployed policy plans on ``r̂``, and a plan exploits the weights the data pin down
least: with one-hot features, a cell the demonstrations visit once needs a large weight to
be visited at all under the unregularised maximum-likelihood fit, and value iteration walks
to it (on clean Four Rooms data, half the seeds). Two things make that visible and
controllable:

* ``deployed_thin_share``, logged for every run: the share of the deployed policy's
  expected visits ``Σ_t D_t(s) / T`` that fall on *thin* cells, visited fewer than ``k``
  times (``evaluator.thin_visits``) by the demonstrations the learner was given.
* ``evaluator.pessimistic=true``: deploy on the pessimistic reward
  ``r̃(s) = r̂(s)`` where ``n(s) ≥ k``, else ``min_s r̂(s)``: a thin cell is assumed as bad
  as the worst the fit knows, the lower-confidence-bound principle of offline RL
  (pessimism where the data give no support; Jin, Yang & Wang, "Is Pessimism Provably
  Efficient for Offline RL?", ICML 2021). It changes only the evaluator's plan of ``r̂``, not
  the fit (``return_relearned`` is the same), nor a policy a learner or defence deploys itself.

The fit's own remedy is ``learner.l2`` (a Gaussian prior on ``ŵ``, the MAP estimate), which
pulls a thinly supported weight towards 0.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from advirl.data import Trajectories, sample_trajectories, trajectory_returns
from advirl.mdp import TabularMDP
from advirl.planning import occupancy, policy_return, soft_value_iteration, uniform_policy, value_iteration

DEPLOYMENTS = ("greedy", "soft")


def deploy(mdp: TabularMDP, reward: np.ndarray, how: str = "greedy") -> np.ndarray:
    """The policy put to work on ``r̂``: value iteration (``"greedy"``, ties to the lowest
    action) or soft value iteration at α = 1 (``"soft"``, the MaxEnt policy itself)."""
    if how == "greedy":
        return value_iteration(mdp, reward).policy
    if how == "soft":
        return soft_value_iteration(mdp, reward, alpha=1.0).policy
    raise ValueError(f"evaluator.deploy: must be one of {DEPLOYMENTS}, got {how!r}")


def visit_counts(mdp: TabularMDP, demos: Trajectories) -> np.ndarray:
    """``n(s)``: how many times the demonstrations stand in ``s`` at ``t < T``, shape ``(S,)``."""
    return np.bincount(demos.states[:, : mdp.horizon].ravel(), minlength=mdp.n_states)


def pessimistic_reward(reward: np.ndarray, thin: np.ndarray) -> np.ndarray:
    """``r̂`` with every ``thin`` cell's reward lowered to ``min_s r̂(s)`` (module docstring)."""
    return np.where(thin, reward.min(), reward)


def thin_share(mdp: TabularMDP, policy: np.ndarray, thin: np.ndarray) -> float:
    """``Σ_t Σ_{s thin} D_t(s) / T``: the share of ``policy``'s expected visits on ``thin`` cells."""
    return float(occupancy(mdp, policy)[0][:, thin].sum() / mdp.horizon)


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
        thin_visits: ``k``: a cell the learner's demonstrations visit fewer times is thin.
        pessimistic: deploy on the pessimistic reward of the thin cells (module docstring).
    """

    deploy: str = "greedy"
    n_eval: int = 1000
    thin_visits: int = 5
    pessimistic: bool = False

    def __post_init__(self) -> None:
        if self.deploy not in DEPLOYMENTS:
            raise ValueError(f"evaluator.deploy: must be one of {DEPLOYMENTS}, got {self.deploy!r}")
        if self.n_eval < 1:
            raise ValueError(f"evaluator.n_eval: must be >= 1, got {self.n_eval}")
        if isinstance(self.thin_visits, bool) or not float(self.thin_visits).is_integer() or self.thin_visits < 1:
            raise ValueError(f"evaluator.thin_visits: must be an integer >= 1, got {self.thin_visits}")

    def evaluate(
        self, mdp: TabularMDP, learned_reward: np.ndarray, rng: np.random.Generator, thin: np.ndarray
    ) -> tuple[np.ndarray, dict[str, float]]:
        """Deploy on ``learned_reward``, learned from data whose ``thin`` cells (:meth:`thin`) the
        pessimistic deployment lowers; return the policy and its metrics."""
        reward = pessimistic_reward(learned_reward, thin) if self.pessimistic else learned_reward
        policy = deploy(mdp, reward, self.deploy)
        return policy, self.score(mdp, policy, rng)

    def thin(self, mdp: TabularMDP, demos: Trajectories) -> np.ndarray:
        """Which cells ``demos`` visit fewer than ``thin_visits`` times, shape ``(S,)``."""
        return visit_counts(mdp, demos) < self.thin_visits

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
