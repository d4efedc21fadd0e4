"""What a defence is: a map from the mixed demonstrations to what the learner is given.

A defence sits between the mix and the learner. It sees the ``N`` mixed trajectories
(it is not told which are the adversary's, nor ``δ``) and hands back the feature estimate
``μ̂_defended`` that the learner is fitted to (with the trajectories it is the mean of, for
a learner that reads them), the reward learned from it, and, for a filter, the
trajectories it kept. MaxEnt IRL sees data only through that estimate, so the relearned
soft policy's return is ``w*ᵀμ̂_defended`` whenever the estimate is achievable (Theorem 1
relative to the defended estimate).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from advirl.data import Trajectories, feature_counts, mean_feature_counts
from advirl.learners import Learner, LearnerResult
from advirl.mdp import TabularMDP
from advirl.planning import policy_return


@dataclass(frozen=True)
class Defended:
    """A defence's answer.

    Attributes:
        estimate: ``μ̂_defended``, shape ``(d,)``.
        learned: the reward learned from the defended data.
        relearned_return: the true return of the relearned soft policy (for a partition,
            the mean over its groups).
        kept: for a filter, which of the mixed trajectories it kept, else ``None``.
        deployed_policy: a policy the defence deploys itself (a partition's vote), else
            ``None`` (then the learner's own, ``learned.deployed``, if it has one, else the
            evaluator's policy of ``learned.reward``).
        vote_margin: for a partition, ``(T, S)``: votes for the winning action minus the runner-up's.
        groups: for a partition, each trajectory's group.
        group_count: for a partition, its number of groups ``k`` (some may be empty).
    """

    estimate: np.ndarray
    learned: LearnerResult
    relearned_return: float
    kept: np.ndarray | None = None
    deployed_policy: np.ndarray | None = None
    vote_margin: np.ndarray | None = field(default=None, repr=False)
    groups: np.ndarray | None = field(default=None, repr=False)
    group_count: int | None = None


class Defence:
    """Maps mixed demonstrations to the learner's input and its fit (module docstring)."""

    name: str = "defence"
    #: Whether the estimate is the mean of the trajectories it keeps (of all, without a
    #: filter), so that a learner reading the trajectories themselves can be given them.
    keeps_trajectories: bool = True

    def __repr__(self) -> str:
        settings = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({settings})"

    def learner_input(
        self, mdp: TabularMDP, demos: Trajectories, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The estimate the learner is fitted to, and the kept mask of a filter, when the
        defence finds them from the data alone; ``None`` when it needs fits on the way.
        A sweep then fits the inputs of a block of points in one batch
        (:meth:`~advirl.learners.Learner.fit_many`)."""
        return None

    def defend(self, mdp: TabularMDP, demos: Trajectories, learner: Learner, rng: np.random.Generator) -> Defended:
        """Learn from ``demos`` through the defence; ``rng`` is the defence's own stream.
        By default: fit the learner to :meth:`learner_input`."""
        found = self.learner_input(mdp, demos, rng)
        if found is None:
            raise NotImplementedError(f"{type(self).__name__}: define learner_input or defend")
        return fitted(mdp, found[0], learner, found[1], demos if self.keeps_trajectories else None)


def fitted(
    mdp: TabularMDP,
    estimate: np.ndarray,
    learner: Learner,
    kept: np.ndarray | None = None,
    demos: Trajectories | None = None,
) -> Defended:
    """Fit ``learner`` to ``estimate``, the mean of ``demos[kept]`` when ``demos`` is given;
    the common ending of every estimate-based defence."""
    used = None if demos is None else demos if kept is None else demos[kept]
    learned = learner.fit(mdp, estimate, used)
    return Defended(estimate, learned, relearned_return(mdp, learned), kept=kept)


def relearned_return(mdp: TabularMDP, learned: LearnerResult) -> float:
    """The true return of the relearned policy; NaN for a learner that has none."""
    return float("nan") if learned.policy is None else policy_return(mdp, learned.policy)


class NoDefence(Defence):
    """Today's pipeline: the learner gets the mixed data's mean ``μ̂_mix``."""

    name = "none"

    def learner_input(self, mdp, demos, rng):
        return mean_feature_counts(mdp, demos), None  # bit for bit the undefended input


class EstimatorDefence(Defence, ABC):
    """A robust estimate of the mean of the per-trajectory feature counts ``φ(τ_n)``.

    The estimate is projected onto the affine hull of the counts, ``m + U Uᵀ(μ̂ − m)``
    with ``m`` their mean and ``U`` an orthonormal basis of their centred span. Every
    trajectory satisfies the affine identities of its features (with one-hot state
    features, ``Σ_s φ_s(τ) = Σ_t γ^t``), and so does every achievable feature expectation;
    a coordinate-wise estimate need not, and MaxEnt IRL then has no finite optimum (its
    weights run to the box along the violated direction). The projection is exact for
    estimates already in the hull (the geometric median and median of means are convex
    combinations of the counts) and changes nothing else.
    """

    keeps_trajectories = False

    @abstractmethod
    def estimate(self, counts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The robust estimate from the ``(N, d)`` counts."""

    def learner_input(self, mdp, demos, rng):
        counts = feature_counts(mdp, demos)
        return affine_projection(self.estimate(counts, rng), counts), None


#: Singular values below this, relative to the largest, span no direction of the data.
RANK_RTOL = 1e-10


def affine_projection(point: np.ndarray, data: np.ndarray) -> np.ndarray:
    """Project ``point`` onto the affine hull of the rows of ``data``."""
    centre = data.mean(axis=0)
    _, singular, vt = np.linalg.svd(data - centre, full_matrices=False)
    if singular.size == 0 or singular[0] == 0:
        return centre
    basis = vt[singular > RANK_RTOL * singular[0]]
    return centre + basis.T @ (basis @ (point - centre))
