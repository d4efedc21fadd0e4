"""What a learner is: dynamics and demonstrations in, a reward (and the policies it implies) out.

Every learner receives the demonstrations' feature expectation ``μ̂``; a learner whose
likelihood reads the state–action pairs themselves (Bayesian IRL) also receives the
trajectories ``μ̂`` was computed from, whenever ``μ̂`` is the mean of some of them (no
defence, or a filter). None of them ever sees the true reward.

What each learner hands back, and what the pipeline scores:

* ``reward``: ``r̂ = φŵ``; the evaluator deploys its greedy (or soft) policy, unless
* ``deployed``: a policy the method deploys itself (apprenticeship learning's mixture),
  scored as ``return_deployed`` in place of the evaluator's policy of ``r̂``;
* ``policy``: the policy the method's own model of the expert implies (MaxEnt's soft
  policy, Bayesian IRL's Boltzmann policy), scored as ``return_relearned``; ``None`` where the
  method has none (``return_relearned`` is then NaN);
* ``also``: further policies it hands back, scored as ``return_<name>``;
* ``metrics``: its own diagnostics, logged as ``learner_<name>``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, NoReturn

import numpy as np

from advirl.errors import LearnerInputError

if TYPE_CHECKING:
    from advirl.data import Trajectories
    from advirl.mdp import TabularMDP


@dataclass(frozen=True)
class LearnerResult:
    """What a learner hands back (module docstring).

    Attributes:
        weights: ``ŵ``, shape ``(d,)``.
        reward: ``r̂ = φŵ``, shape ``(S,)``.
        policy: the relearned policy ``(T, S, A)``, or ``None``.
        iterations: optimiser iterations (samples per chain for a sampler).
        gap: ``‖μ̂ − μ‖_∞`` between the data and the relearned policy's features (or the
            deployed policy's, for a learner that deploys its own), at the end.
        converged: whether the stopping rule was met.
        trace: the objective per iteration.
        seconds: wall time.
        deployed: a policy the learner deploys itself, else ``None``.
        also: further policies, scored as ``return_<name>``.
        metrics: the learner's own diagnostics, logged as ``learner_<name>``.
    """

    weights: np.ndarray
    reward: np.ndarray
    policy: np.ndarray | None
    iterations: int
    gap: float
    converged: bool
    trace: list[float] = field(repr=False)
    seconds: float = 0.0
    deployed: np.ndarray | None = field(default=None, repr=False)
    also: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    metrics: dict[str, float] = field(default_factory=dict)


class Learner(ABC):
    """An IRL learner (module docstring)."""

    #: The config member's name.
    name: ClassVar[str] = "learner"
    #: Whether :meth:`fit_many` runs its fits as one batch (worth prefitting a sweep's block).
    batches: ClassVar[bool] = False

    @property
    def matches_features(self) -> bool:
        """Whether the relearned policy's features equal the data's at the optimum (to the
        stopping rule), which Theorem 1's prediction ``w*ᵀμ̂`` of its return assumes;
        ``theorem1_*`` is NaN for a learner that does not."""
        return False

    @abstractmethod
    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        """Learn from the feature expectation ``μ̂`` (and ``demos``, the trajectories it is the
        mean of, when known). Only the dynamics and features of ``mdp`` may be used."""

    def fit_many(self, mdp: TabularMDP, mu_hats: np.ndarray) -> list[LearnerResult]:
        """:meth:`fit` for each row of ``mu_hats`` ``(K, d)``."""
        return [self.fit(mdp, mu_hat) for mu_hat in np.asarray(mu_hats, dtype=float)]

    def refuse(self, what: str) -> NoReturn:
        """Raise the error for a defence or metric ``what`` that does not apply to this learner."""
        raise LearnerInputError(f"learner={self.name} {what}")


def check_mu_hats(mdp: TabularMDP, mu_hats: np.ndarray) -> np.ndarray:
    """``mu_hats`` as a finite ``(K, d)`` float array, or a ``ValueError`` that names the shape."""
    mu_hats = np.asarray(mu_hats, dtype=float)
    if mu_hats.ndim != 2 or mu_hats.shape[1] != mdp.n_features or not np.all(np.isfinite(mu_hats)):
        raise ValueError(f"mu_hat: expected {mdp.n_features} finite features per fit, got shape {mu_hats.shape[1:]}")
    return mu_hats


class PrefittedLearner(Learner):
    """``learner``, with its fits of one world to the rows of ``mu_hats`` done ahead in one
    batch (:meth:`Learner.fit_many`): :meth:`fit` answers those from memory, bit for bit
    what it would compute, and computes anything else. Raises what the batch raises."""

    def __init__(self, learner: Learner, mdp: TabularMDP, mu_hats: np.ndarray):
        self.learner = learner
        self.name = learner.name  # type: ignore[misc]  # the instance answers for the member it wraps
        self._world = mdp
        self._fits = {mu.tobytes(): fit for mu, fit in zip(mu_hats, learner.fit_many(mdp, mu_hats), strict=True)}

    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        found = self._fits.get(np.asarray(mu_hat, dtype=float).tobytes()) if mdp is self._world else None
        return found if found is not None else self.learner.fit(mdp, mu_hat, demos)

    def fit_many(self, mdp: TabularMDP, mu_hats: np.ndarray) -> list[LearnerResult]:
        return self.learner.fit_many(mdp, mu_hats)

    @property
    def matches_features(self) -> bool:
        return self.learner.matches_features
