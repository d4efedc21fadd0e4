"""What a planning adversary knows: the white box of the thesis, or estimates from demonstrations.

The thesis' adversary knows the dynamics ``P``, the true reward ``w*`` and the victim's
expert demonstrations exactly (``knowledge=white``). A black-box adversary sees
demonstrations only: ``n_observed`` expert trajectories, the victim's own first ones
(``observed=same``) or an independent sample of the expert (``observed=fresh``). From
them it estimates what it does not know, plans its attack in the world it believes in,
and its policy is then executed, and judged, in the true world.

* ``dynamics``: ``P̂`` is the posterior mean of a Dirichlet prior on each row
  ``P(· | s, a)``, concentration ``prior`` on every successor of its support, updated by
  the observed transition counts ``n(s, a, s')``:

      P̂(s' | s, a) = (n(s, a, s') + prior·[s' ∈ support(s)]) / (n(s, a) + prior·|support(s)|).

  A pair never observed gets the prior: the uniform distribution on its support. The
  support is ``local`` (the cell itself and its four neighbours: the adversary knows the
  map's cells, not the walls between them or where a move leads) or ``all`` states
  (dense rows, ``S²A`` entries). A successor observed outside the support is counted too.
* ``reward``: ``ŵ`` is the adversary's own MaxEnt IRL fit to the observed feature mean
  ``μ̂_obs``, in the world it believes in, to the tolerance of :func:`reward_tolerance`: it
  tightens as ``1/√n``, so that ``ŵ → w*`` as ``n → ∞`` up to what the data cannot see (with
  one-hot features, a constant; a fixed tolerance leaves an optimisation error that no
  amount of data removes).
* ``black``: both.

A non-white adversary also does not know the expert's policy or the victim's ``μ̂_E``: it
uses the empirical policy of what it observed (uniform where it observed nothing) and the
observed feature mean ``μ̂_obs`` as the centre of its ball, with radius ``(1 − margin)·ε``.
Few observations, or a diffuse ``P̂``, may put ``μ̂_obs`` further than that from every
policy of its world (``ε̂_min`` of the believed world exceeds the radius): it then plays
the policy that comes closest to what it saw (``attack_radius_planned = ε̂_min``).
The budget is judged against the victim's ``μ̂_E`` in the true world, where the executed
policy may leave the ball: ``attack_budget_violation = max(0, ‖μ_P(π) − μ̂_E‖_p − ε)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from advirl.attackers.flow import policy_from_occupancy
from advirl.attackers.result import AttackResult, make_result
from advirl.data import Trajectories, mean_feature_counts, sample_trajectories
from advirl.errors import ConfigError, InfeasibleBudgetError, SolverError
from advirl.learners import MaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import occupancy, policy_return

LEVELS = ("white", "dynamics", "reward", "black")
OBSERVED = ("same", "fresh")
SUPPORTS = ("local", "all")
#: A ball within this share of its radius of ``ε̂_min`` may fail to solve: the closest policy is played.
NEAR = 1e-3
#: Dense rows beyond this many entries (``S²A``) are refused: use the local support.
MAX_DENSE = 5 * 10**7


class Planner(Protocol):
    """What the adversary needs of the attacker whose program it solves in its believed world
    (:class:`advirl.attackers.base.OccupancyAttacker` is one)."""

    name: str
    norm: float

    def closest(self, mdp: TabularMDP, mu_expert: np.ndarray) -> tuple[float, np.ndarray, str]:
        """``ε_min`` in ``mdp``, the policy that attains it, and the solver's status."""
        ...

    def objective_of(self, mdp: TabularMDP, result: AttackResult) -> float:
        """The attacker's own objective for ``result``'s policy in ``mdp``."""
        ...

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """The attack in ``mdp``, on validated inputs."""
        ...


@dataclass(frozen=True)
class Knowledge:
    """The adversary's knowledge (``attacker.knowledge`` and its settings).

    Attributes:
        level: ``white``, ``dynamics``, ``reward`` or ``black``.
        n_observed: expert demonstrations it observes; ``None``: as many as the victim has (``n_demos``).
        observed: ``same`` (the victim's first ``n_observed``) or ``fresh`` (an independent sample).
        prior: the Dirichlet concentration on each successor of the support, ``> 0``.
        prior_support: ``local`` (the cell and its grid neighbours) or ``all`` states.
        margin: plan with the radius ``(1 − margin)·ε``, ``0 ≤ margin < 1``.
    """

    level: str = "white"
    n_observed: int | None = None
    observed: str = "same"
    prior: float = 1.0
    prior_support: str = "local"
    margin: float = 0.0

    def __post_init__(self) -> None:
        if (
            self.n_observed is not None
            and not isinstance(self.n_observed, bool)
            and float(self.n_observed).is_integer()
        ):
            object.__setattr__(self, "n_observed", int(self.n_observed))
        checks = [
            (self.level in LEVELS, f"attacker.knowledge={self.level!r}: must be one of {', '.join(LEVELS)}"),
            (self.observed in OBSERVED, f"attacker.observed={self.observed!r}: must be same or fresh"),
            (
                self.prior_support in SUPPORTS,
                f"attacker.prior_support={self.prior_support!r}: must be local or all",
            ),
            (
                self.n_observed is None or (type(self.n_observed) is int and self.n_observed >= 1),
                f"attacker.n_observed={self.n_observed}: must be an integer >= 1, or null for n_demos",
            ),
            (
                np.isfinite(self.prior) and self.prior > 0,
                f"attacker.prior={self.prior}: the Dirichlet concentration must be > 0 (unseen pairs get the prior)",
            ),
            (0 <= self.margin < 1, f"attacker.margin={self.margin}: must lie in [0, 1)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)

    @property
    def white(self) -> bool:
        return self.level == "white"

    def observe(
        self, mdp: TabularMDP, expert: Trajectories | None, expert_policy: np.ndarray, rng: np.random.Generator
    ) -> Trajectories:
        """The expert demonstrations the adversary sees."""
        if self.observed == "fresh" and self.n_observed is not None:
            return sample_trajectories(mdp, expert_policy, self.n_observed, rng)
        if expert is None:
            raise ValueError(f"attacker.observed={self.observed}: the attack needs the victim's demonstrations")
        n = self.n_observed or len(expert)
        if self.observed == "fresh":
            return sample_trajectories(mdp, expert_policy, n, rng)
        if n > len(expert):
            raise ConfigError(
                f"attacker.n_observed={n} with attacker.observed=same: the victim has only "
                f"n_demos={len(expert)}; lower it, or use attacker.observed=fresh"
            )
        return expert[:n]

    def believed_world(self, mdp: TabularMDP, seen: Trajectories) -> TabularMDP:
        """The world the adversary plans in: its estimates where it lacks knowledge."""
        transitions = mdp.transitions
        if self.level in ("dynamics", "black"):
            transitions = estimate_dynamics(mdp, seen, self.prior, self.prior_support)
        world = replace_world(mdp, transitions, mdp.reward_weights)
        if self.level in ("reward", "black"):
            weights = estimate_reward(world, mean_feature_counts(world, seen), len(seen))
            world = replace_world(world, transitions, weights)
        return world

    def attack(
        self,
        attacker: Planner,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert: Trajectories | None,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """Observe, estimate, plan in the believed world, and execute in ``mdp``."""
        if expert_policy is None:
            raise ValueError(f"attacker.knowledge={self.level}: the attack needs the expert's policy to observe it")
        seen = self.observe(mdp, expert, expert_policy, rng)
        world = self.believed_world(mdp, seen)
        return planned_and_executed(attacker, mdp, world, seen, mu_expert, epsilon, self.margin, rng)


def replace_world(mdp: TabularMDP, transitions: sp.csr_matrix, weights: np.ndarray) -> TabularMDP:
    if transitions is mdp.transitions and weights is mdp.reward_weights:
        return mdp
    return TabularMDP(
        transitions, mdp.initial, mdp.horizon, mdp.features, weights, mdp.discount, mdp.grid, f"{mdp.name}-believed"
    )


def planned_and_executed(
    attacker: Planner,
    mdp: TabularMDP,
    world: TabularMDP,
    seen: Trajectories,
    mu_expert: np.ndarray,
    epsilon: float,
    margin: float = 0.0,
    rng: np.random.Generator | None = None,
) -> AttackResult:
    """``attacker``'s plan in ``world`` around the observed features, executed in ``mdp``.

    The plan's ball has radius ``(1 − margin)·ε``; where ``world`` has no policy that close
    to the observed mean (its ``ε̂_min`` is larger), the plan is the policy that comes
    closest (status ``closest``, radius ``ε̂_min``). The result's distance, return and
    occupancy are the true world's, against the victim's ``μ̂_E``; its objective and solve
    time are the plan's. ``diagnostics`` holds the plan's radius, distance and return (in
    ``world``, under its reward), ``ε̂_min``, the attacker's objective for the executed
    policy in ``mdp`` (``attack_objective_true``; ``attack_objective`` is the plan's), and
    the estimation errors:
    ``estimate_dynamics_l1`` (``‖P̂(·|s,a) − P(·|s,a)‖₁`` averaged over the observed
    transitions, :func:`dynamics_error`) and ``estimate_reward_corr`` (Pearson's
    correlation of ``ŵ`` and ``w*``), NaN where the world holds the truth.
    """
    mu_seen = mean_feature_counts(mdp, seen)
    radius = (1 - margin) * epsilon
    start = time.perf_counter()
    floor, nearest, status = attacker.closest(world, mu_seen)
    planned = None
    if floor < radius:
        try:
            planned = attacker._attack(
                world, mu_seen, radius, expert_policy=empirical_policy(mdp, seen), rng=rng or np.random.default_rng(0)
            )
        except InfeasibleBudgetError:  # an attacker whose own program is narrower (split) may find it empty
            pass
        except SolverError:  # a ball barely wider than ε̂_min may defeat the solver; a wider one must not
            if radius - floor > NEAR * radius:
                raise
    if planned is None:
        radius = floor
        planned = make_result(
            attacker=attacker.name,
            mdp=world,
            policy=nearest,
            mu_expert=mu_seen,
            epsilon=floor,
            norm=attacker.norm,
            status=f"closest ({status})",
            objective=0.0,
            solve_time=0.0,
        )
        planned = replace(planned, objective=attacker.objective_of(world, planned))
    planned = replace(planned, solve_time=time.perf_counter() - start)
    if planned.components:  # the Markov policy of the mixture, as the components run in mdp
        x = np.sum([share * occupancy(mdp, policy)[1] for share, policy in planned.components], axis=0)
        policy = policy_from_occupancy(x)
    else:
        policy = planned.policy
        x = occupancy(mdp, policy)[1]
    result = make_result(
        attacker=planned.attacker,
        mdp=mdp,
        policy=policy,
        occupancy=x,
        mu_expert=mu_expert,
        epsilon=epsilon,
        norm=planned.norm,
        status=planned.status,
        objective=planned.objective,
        solve_time=planned.solve_time,
    )
    knew_dynamics = (world.transitions != mdp.transitions).nnz == 0
    knew_reward = np.array_equal(world.reward_weights, mdp.reward_weights)
    diagnostics = {
        "attack_radius_planned": radius,
        "attack_epsilon_min_planned": floor,
        "attack_distance_planned": planned.distance,
        "attack_return_planned": policy_return(world, planned.policy),
        "estimate_dynamics_l1": np.nan if knew_dynamics else dynamics_error(mdp, world, seen),
        "estimate_reward_corr": (
            np.nan if knew_reward else float(np.corrcoef(world.reward_weights, mdp.reward_weights)[0, 1])
        ),
        "n_observed": float(len(seen)),
    }
    result = replace(result, components=planned.components)
    return replace(result, diagnostics=diagnostics | {"attack_objective_true": attacker.objective_of(mdp, result)})


def transition_counts(mdp: TabularMDP, seen: Trajectories) -> sp.csr_matrix:
    """``n(s, a, s')`` as a sparse ``(S·A, S)`` matrix, row ``s·A + a``."""
    S, A = mdp.n_states, mdp.n_actions
    rows = (seen.states[:, :-1] * A + seen.actions).ravel()
    counts = sp.csr_matrix((np.ones(rows.size), (rows, seen.states[:, 1:].ravel())), shape=(S * A, S))
    counts.sum_duplicates()
    return counts


def prior_support(mdp: TabularMDP, support: str) -> sp.csr_matrix:
    """The successors a row's prior covers, as a 0/1 sparse ``(S·A, S)`` matrix."""
    S, A = mdp.n_states, mdp.n_actions
    if support == "all":
        if S * S * A > MAX_DENSE:
            raise ConfigError(
                f"attacker.prior_support=all: dense rows of {S} states and {A} actions hold "
                f"{S * S * A:.3g} entries (at most {MAX_DENSE:.3g}); use attacker.prior_support=local"
            )
        columns = np.tile(np.arange(S), S * A)
        return sp.csr_matrix((np.ones(columns.size), columns, np.arange(0, columns.size + 1, S)), shape=(S * A, S))
    if mdp.grid is None:
        raise ConfigError(f"attacker.prior_support=local needs a grid world; {mdp.name} has none: use all")
    rows, cols = mdp.grid.shape
    index = np.full((rows + 2, cols + 2), -1)
    r, c = mdp.grid.cells[:, 0] + 1, mdp.grid.cells[:, 1] + 1
    index[r, c] = np.arange(S)
    near = np.stack([index[r + dr, c + dc] for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))], axis=1)
    state, successor = np.nonzero(near >= 0)
    cells = sp.csr_matrix((np.ones(state.size), (state, near[state, successor])), shape=(S, S))
    return cells[np.repeat(np.arange(S), A)]


def estimate_dynamics(mdp: TabularMDP, seen: Trajectories, prior: float, support: str = "local") -> sp.csr_matrix:
    """The posterior mean ``P̂`` of the Dirichlet prior given the observed transitions (see the module)."""
    pseudo = transition_counts(mdp, seen) + prior * prior_support(mdp, support)
    totals = np.asarray(pseudo.sum(axis=1)).ravel()
    return sp.csr_matrix(sp.diags(1.0 / totals) @ pseudo)


def dynamics_error(mdp: TabularMDP, world: TabularMDP, seen: Trajectories) -> float:
    """``Σ_{s,a} n(s,a) ‖P̂(·|s,a) − P(·|s,a)‖₁ / Σ_{s,a} n(s,a)``: the error per observed
    transition. Weighted by the visits, it falls as ``n`` grows; an unweighted mean over the
    pairs seen would not, as every new pair seen once enters it with an error near the prior's."""
    visits = np.asarray(transition_counts(mdp, seen).sum(axis=1)).ravel()
    errors = np.asarray(abs(world.transitions - mdp.transitions).sum(axis=1)).ravel()
    return float(visits @ errors / visits.sum())


#: ``c`` in :func:`reward_tolerance`.
REWARD_TOL = 1e-3
#: The tightest tolerance: L-BFGS reaches 1e-8 on CliffWorld's exact ``μ_E`` (ŵ's correlation
#: with ``w*`` 0.997) and stalls short of 1e-9.
REWARD_TOL_FLOOR = 1e-8


def reward_tolerance(n_observed: float) -> float:
    """The tolerance of the reward fit to ``n`` demonstrations: ``max(c/√n, 10⁻⁸)``, ``c = 10⁻³``.

    The fit stops at ``‖μ̂_obs − μ(ŵ)‖_∞ ≤ tol``. Its weights then err by about
    ``tol/λ_min(H)`` (``H`` the Fisher matrix, :mod:`advirl.sensitivity`), against a
    sampling error of about ``1/√(n λ_min)``, ``λ_min`` the smallest eigenvalue on the
    directions the data identify: ``c/√n`` keeps the first below the second for
    ``λ_min ≥ c²``, and it goes to zero with ``n``, so ``ŵ`` is consistent there. With
    ``n = ∞`` (the exact ``μ_E``) it is the floor."""
    return max(REWARD_TOL / np.sqrt(float(n_observed)), REWARD_TOL_FLOOR)


def estimate_reward(world: TabularMDP, mu_observed: np.ndarray, n_observed: float) -> np.ndarray:
    """``ŵ``: MaxEnt IRL fitted in ``world`` to the mean features ``μ̂_obs`` of ``n``
    observed demonstrations, to :func:`reward_tolerance` (``n = inf``: ``μ̂_obs`` is exact)."""
    return MaxEntIRL(tol=reward_tolerance(n_observed)).fit(world.without_reward(), mu_observed).weights


def empirical_policy(mdp: TabularMDP, seen: Trajectories) -> np.ndarray:
    """``π̂_t(a|s)``: the observed action frequencies at ``(t, s)``, uniform where none was observed."""
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    counts = np.zeros((T, S, A))
    t = np.broadcast_to(np.arange(T), seen.actions.shape)
    np.add.at(counts, (t, seen.states[:, :-1], seen.actions), 1.0)
    return policy_from_occupancy(counts)
