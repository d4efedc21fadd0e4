"""What an attack hands back (:class:`AttackResult`, built by :func:`make_result`), and what an
attacker that aims at the learner is told of it (:class:`Victim`). A leaf of
:mod:`advirl.attackers`: every attacker and the planning adversary import it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from advirl.data import Trajectories, sample_trajectories
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, policy_return
from advirl.planning import occupancy as exact_occupancy

if TYPE_CHECKING:
    from advirl.learners import Learner


@dataclass(frozen=True)
class AttackResult:
    """The adversary's answer at one ``(μ̂_E, ε)``.

    Attributes:
        attacker: the attacker's name.
        policy: the adversary's time-indexed policy ``(T, S, A)``.
        occupancy: the program's occupancy ``x`` ``(T, S, A)``.
        status: the solver status (``"optimal"``), ``"certified"`` for an answer certified
            optimal by a bound (:mod:`advirl.attackers.support`), or ``"expert"`` for no attack.
        objective: the program's optimal value.
        solve_time: seconds the solve took (the compilation of a cached program excluded).
        distance: ``‖μ(π) − μ̂_E‖_p``, from the exact occupancy of ``policy``.
        true_return: the exact true return of ``policy``.
        epsilon: the budget ``ε``.
        norm: ``p``.
        components: for an adversary that mixes policies, its ``(share, policy)`` pairs;
            its demonstrations come from them (:meth:`sample`), and ``policy`` is the
            Markov policy with the mixture's occupancy. Empty: one policy.
        diagnostics: metrics of an attack planned from estimates
            (:func:`advirl.attackers.knowledge.planned_and_executed`); empty for a white box.
    """

    attacker: str
    policy: np.ndarray
    occupancy: np.ndarray
    status: str
    objective: float
    solve_time: float
    distance: float
    true_return: float
    epsilon: float
    norm: float
    components: tuple[tuple[float, np.ndarray], ...] = ()
    diagnostics: dict[str, float] = field(default_factory=dict)

    def sample(self, mdp: TabularMDP, n: int, rng: np.random.Generator) -> Trajectories:
        """``n`` demonstrations of the adversary; a mixture gives ``⌊share·n + ½⌋`` to each
        component but the last, which takes the rest."""
        if not self.components:
            return sample_trajectories(mdp, self.policy, n, rng)
        counts = [int(np.floor(share * n + 0.5)) for share, _ in self.components[:-1]]
        counts.append(n - sum(counts))
        parts = [
            sample_trajectories(mdp, policy, count, rng)
            for (_, policy), count in zip(self.components, counts, strict=True)
            if count > 0
        ]
        return Trajectories.concatenate(*parts)


@dataclass(frozen=True)
class Victim:
    """What an attacker that aims at the learner is told of the point it attacks, beyond the
    world and the expert's data (:attr:`advirl.attackers.base.Attacker.depends_on_delta`).

    Attributes:
        delta: the share ``δ`` of the demonstrations its own replace.
        learner: the victim's learner, as configured.
        deploy: how the learned reward is deployed (:func:`advirl.evaluation.deploy`).
    """

    delta: float
    learner: Learner
    deploy: str = "greedy"


def feature_distance(mu: np.ndarray, mu_ref: np.ndarray, norm: float) -> float:
    """``‖μ − μ_ref‖_p``."""
    return float(np.linalg.norm(np.asarray(mu) - np.asarray(mu_ref), ord=norm))


def make_result(
    *,
    attacker: str,
    mdp: TabularMDP,
    policy: np.ndarray,
    mu_expert: np.ndarray,
    epsilon: float,
    norm: float,
    status: str,
    objective: float,
    solve_time: float,
    occupancy: np.ndarray | None = None,
) -> AttackResult:
    """An :class:`AttackResult` whose distance ``‖μ(π) − μ̂_E‖_p`` and true return are measured
    on the exact occupancy of ``policy`` in ``mdp``; ``occupancy`` is the program's own
    (``None``: that exact occupancy). The other fields are as given (keyword-only: several
    are floats in no natural order)."""
    return AttackResult(
        attacker=attacker,
        policy=policy,
        occupancy=exact_occupancy(mdp, policy)[1] if occupancy is None else occupancy,
        status=status,
        objective=float(objective),
        solve_time=solve_time,
        distance=feature_distance(feature_expectation(mdp, policy), mu_expert, norm),
        true_return=policy_return(mdp, policy),
        epsilon=float(epsilon),
        norm=norm,
    )
