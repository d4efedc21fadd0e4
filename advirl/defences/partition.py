"""Partition and vote (in the spirit of COPA, Wu et al., ICLR 2022).

The demonstrations are split into ``k`` disjoint groups by a keyed hash of each
trajectory's content (BLAKE2b, keyed from the defence's seed stream): where a trajectory
lands depends on it alone. One reward is learned per non-empty group, each is planned
greedily, and the deployed policy takes, at every ``(t, s)``, the action most groups
choose (ties to the lowest action).

**Certificate.** The counterfactual is the *clean data*: the ``N`` expert demonstrations
the mix drew from, with the ``n`` that the adversary's replaced put back and the
adversary's ``n`` taken out, partitioned with the same key. The poisoned and the clean
data then differ in at most ``m = min(k, 2n)`` groups: up to ``n`` gained an adversarial
demonstration and up to ``n`` others lost an expert one (each group keeps the rest of its
demonstrations, whatever the adversary's content). At ``(t, s)`` let the margin be the
winning action's votes minus the runner-up's. A group that differs moves at most one
vote, which changes the margin by at most 2; so where the margin exceeds ``2m`` the
deployed action is the one the clean data would vote for. ``certified_fraction`` is the
share of the deployed policy's visits, ``(1/T) Σ_t Σ_s D_t(s)·[margin_t(s) > 2m]``, at
which the action is certified (:func:`advirl.defences.metrics.defence_metrics`). A margin
is at most ``k``, so with ``n = δN`` replaced demonstrations only ``k > 4δN`` groups can
certify anything. (Were the adversary's demonstrations *added* to the expert's instead,
``m = min(k, n)`` would do.)

The relearned return is the mean over groups of each group's relearned soft policy, and
the defended estimate the mean of the groups' feature means, so Theorem 1 holds group by
group and on average.
"""

from __future__ import annotations

import hashlib

import numpy as np

from advirl.data import Trajectories, feature_counts
from advirl.defences.base import Defence, Defended, relearned_return
from advirl.defences.robust_mean import check_count
from advirl.learners import Learner, LearnerResult, MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import soft_model, value_iteration


def hash_groups(demos: Trajectories, groups: int, key: bytes) -> np.ndarray:
    """Each trajectory's group, ``BLAKE2b_key(states, actions) mod k``: fixed by its content."""
    rows = np.concatenate([demos.states, demos.actions], axis=1).astype(np.int64)
    digests = [hashlib.blake2b(row.tobytes(), key=key, digest_size=8).digest() for row in rows]
    return np.array([int.from_bytes(d, "little") % groups for d in digests])


def vote(policies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Majority vote of ``(k, T, S, A)`` one-hot policies: the voted one-hot policy and the margins ``(T, S)``."""
    counts = policies.sum(axis=0)
    ranked = np.sort(counts, axis=-1)
    margin = ranked[..., -1] - (ranked[..., -2] if counts.shape[-1] > 1 else 0)
    winner = np.argmax(counts, axis=-1)
    return np.eye(counts.shape[-1])[winner], margin


class Partition(Defence):
    """Learn one reward per hashed group of demonstrations and deploy their majority vote.

    Args:
        groups: ``k ≥ 1``.
    """

    name = "partition"

    def __init__(self, groups: int = 25):
        self.groups = check_count("groups", groups)

    def defend(self, mdp: TabularMDP, demos: Trajectories, learner: Learner, rng: np.random.Generator) -> Defended:
        if not isinstance(learner, MaxEntIRL):
            learner.refuse(
                "is not a MaxEnt learner: defence=partition votes the greedy policies of MaxEnt fits to its groups' "
                "feature means and scores the soft policy of their mean weights; use learner=maxent or robust_maxent"
            )
        key = rng.bytes(16)
        group = hash_groups(demos, self.groups, key)
        counts = feature_counts(mdp, demos)
        means = np.stack([counts[group == g].mean(axis=0) for g in np.unique(group)])
        fits = learner.fit_many(mdp, means)
        deployed, margin = vote(np.stack([value_iteration(mdp, fit.reward).policy for fit in fits]))
        weights = np.mean([fit.weights for fit in fits], axis=0)
        learned = LearnerResult(
            weights=weights,
            reward=mdp.features @ weights,
            policy=soft_model(mdp.without_reward(), weights).policy,
            iterations=sum(fit.iterations for fit in fits),
            gap=max(fit.gap for fit in fits),
            converged=all(fit.converged for fit in fits),
            trace=[],
            seconds=sum(fit.seconds for fit in fits),
        )
        estimate = means.mean(axis=0)
        relearned = float(np.mean([relearned_return(mdp, fit) for fit in fits]))
        return Defended(
            estimate,
            learned,
            relearned,
            deployed_policy=deployed,
            vote_margin=margin,
            groups=group,
            group_count=self.groups,
        )
