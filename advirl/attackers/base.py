"""The attacker interface (:class:`Attacker`), and the shared machinery of occupancy-measure
programs (:class:`OccupancyAttacker`). What an attack returns is in :mod:`advirl.attackers.result`."""

from __future__ import annotations

import importlib.util
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from advirl.attackers.dual import DualNotConverged, DualSolution, InfeasibleCertificate, solve_entropy_dual
from advirl.attackers.flow import FlowPolytope, policy_from_occupancy
from advirl.attackers.kkt import check_options, clarabel_options
from advirl.attackers.knowledge import Knowledge
from advirl.attackers.result import AttackResult, Victim, make_result
from advirl.data import Trajectories
from advirl.errors import ConfigError, InfeasibleBudgetError, SolverError
from advirl.mdp import TabularMDP
from advirl.memo import BoundedCache
from advirl.planning import policy_return

if TYPE_CHECKING:  # cvxpy is imported where a program is built or solved: its import is slow
    import cvxpy as cp


#: What :class:`~advirl.attackers.knowledge.Knowledge` takes besides the level.
KNOWLEDGE_SETTINGS = ("n_observed", "observed", "prior", "prior_support", "margin")
#: How an entropy-regularised program is solved: by its dual (p = 2), a conic program, or the dual where it applies.
METHODS = ("auto", "dual", "conic")


def parse_norm(norm: float | int | str) -> float:
    """``p`` of the stealth constraint: 1, 2 or ∞ (``"inf"``)."""
    p = float(norm)
    if p not in (1.0, 2.0, np.inf):
        raise ValueError(f"norm: must be 1, 2 or inf, got {norm!r}")
    return p


#: cvxpy solvers and the module behind each, to check the common ones without importing cvxpy.
SOLVER_MODULES = {"CLARABEL": "clarabel", "SCS": "scs", "OSQP": "osqp", "ECOS": "ecos", "HIGHS": "highspy"}


def check_solver(name: str) -> None:
    """Raise ``ValueError`` unless cvxpy can use solver ``name``; asks cvxpy (and imports it)
    only for a solver whose module is not found by the fast check."""
    module = SOLVER_MODULES.get(name)
    if module is not None and importlib.util.find_spec(module) is not None:
        return
    import cvxpy as cp

    if name not in cp.installed_solvers():
        raise ValueError(f"solver: {name!r} is not installed; installed are {cp.installed_solvers()}")


def cvxpy_norm(p: float) -> int | str:
    """``p`` as cvxpy's ``norm`` takes it: 1, 2 or ``"inf"``."""
    return "inf" if p == np.inf else int(p)


class Attacker(ABC):
    """Produces a demonstrator policy given the expert's empirical features ``μ̂_E`` and a budget ``ε``.

    :meth:`attack` validates its inputs once, here, for every attacker; subclasses
    implement :meth:`_attack` on inputs known to be well-formed.
    """

    name: str = "attacker"
    norm: float = 2.0
    #: Whether the answer depends on ``δ`` (and on the learner and the deployment: a
    #: :class:`Victim`). ``False``: one attack serves every ``δ`` of a world, seed and ``ε``,
    #: which the launcher's blocks and the attack cache rely on; ``True``: :meth:`attack`
    #: needs ``victim``, and its points are blocks of one ``δ`` (:mod:`advirl.tasks`).
    depends_on_delta: ClassVar[bool] = False

    def __repr__(self) -> str:
        settings = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({settings})"

    def attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None = None,
        expert: Trajectories | None = None,
        rng: np.random.Generator | None = None,
        victim: Victim | None = None,
    ) -> AttackResult:
        """Return the adversary's policy; ``expert_policy``, the victim's demonstrations
        ``expert``, ``rng`` and ``victim`` serve attackers that need them (``expert``: an
        adversary that observes them, :mod:`advirl.attackers.knowledge`; ``victim``: one
        that :attr:`depends_on_delta`, which alone reads it).

        Raises:
            ValueError: ``mu_expert`` is not ``d`` finite numbers, ``ε`` is negative or not
                finite, or ``victim`` is missing where the attacker needs it.
            InfeasibleBudgetError: ``ε`` is below the smallest achievable feature distance.
            SolverError: the solver failed.
        """
        mu = np.asarray(mu_expert, dtype=float)
        if mu.shape != (mdp.n_features,):
            raise ValueError(f"mu_expert: expected shape ({mdp.n_features},), got {mu.shape}")
        if not np.all(np.isfinite(mu)):
            raise ValueError(f"mu_expert: non-finite entry at k={int(np.flatnonzero(~np.isfinite(mu))[0])}")
        if not (epsilon >= 0 and np.isfinite(epsilon)):
            raise ValueError(f"epsilon: the stealth budget must be a finite number >= 0, got {epsilon}")
        rng = rng if rng is not None else np.random.default_rng(0)
        if self.depends_on_delta:
            if victim is None:
                raise ValueError(
                    f"attacker {self.name!r} aims at the learner: pass victim=Victim(delta, learner, deploy)"
                )
            return self._aimed(mdp, mu, float(epsilon), victim, expert_policy=expert_policy, rng=rng)
        return self._observed(mdp, mu, float(epsilon), expert=expert, expert_policy=expert_policy, rng=rng)

    def _observed(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert: Trajectories | None,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """The attack of an attacker whose answer serves every ``δ``, from what it observes of
        the victim's data: by default it knows the world and ``μ̂_E``, and calls :meth:`_attack`."""
        return self._attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)

    @abstractmethod
    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """The attack on validated inputs."""

    def _aimed(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        victim: Victim,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """The attack on validated inputs of an attacker that :attr:`depends_on_delta`, at ``victim``."""
        raise NotImplementedError(f"{type(self).__name__} depends on delta but implements no _aimed")


@dataclass
class OccupancyProgram:
    """A compiled cvxpy problem over the pruned occupancy polytope, re-solved with new parameters."""

    polytope: FlowPolytope
    x: cp.Variable
    mu_expert: cp.Parameter
    epsilon: cp.Parameter
    problem: cp.Problem
    extra: dict[str, cp.Parameter]


# Compiled programs, per process: a sweep re-solves each (world, program) with new parameters.
_PROGRAMS = BoundedCache(8)
_POLYTOPES = BoundedCache(8)


def polytope(mdp: TabularMDP) -> FlowPolytope:
    return _POLYTOPES.get(mdp.fingerprint(), lambda: FlowPolytope(mdp))


class OccupancyAttacker(Attacker):
    """An attacker that optimises over occupancies within ``ε`` of ``μ̂_E`` (thesis eq. 4.4).

    Feasible set: ``x ≥ 0``, Bellman flow from ``p0``, and ``‖F x − μ̂_E‖_p ≤ ε``.
    Subclasses supply the objective.

    Args:
        norm: ``p`` of the stealth constraint (1, 2 or ``"inf"``).
        solver: a cvxpy solver name; Clarabel by default.
        solver_options: keyword options passed to the solver (for Clarabel, these are
            its settings; ``direct_solve_method`` is chosen by the program's size unless
            given, :mod:`advirl.attackers.kkt`).
        knowledge, n_observed, observed, prior, prior_support, margin: what the adversary
            knows (:class:`~advirl.attackers.knowledge.Knowledge`); ``white`` by default.
    """

    #: L-BFGS gradient tolerance of the entropy dual (attackers that have one).
    dual_gtol: float = 1e-9
    #: Whether :meth:`_attack` solves the entropy-regularised program by its dual.
    use_dual: bool = False
    #: What the adversary knows (:mod:`advirl.attackers.knowledge`).
    knowledge: Knowledge

    def __init__(
        self,
        norm: float | str = 2,
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
        knowledge: str = "white",
        **settings: Any,
    ):
        self.norm = parse_norm(norm)
        self.solver = str(solver).upper()
        check_solver(self.solver)
        self.solver_options = dict(solver_options or {})
        check_options(self.solver, self.solver_options)
        try:
            self.knowledge = Knowledge(knowledge, **settings)
        except TypeError as err:  # an unknown setting
            raise ConfigError(f"attacker: {err}; the knowledge settings are {KNOWLEDGE_SETTINGS}") from None

    def _observed(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert: Trajectories | None,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        """A white box plans in the true world (:meth:`_attack`); any other adversary
        observes, estimates and plans in the world it believes in (:meth:`Knowledge.attack`)."""
        if self.knowledge.white:
            return self._attack(mdp, mu_expert, epsilon, expert_policy=expert_policy, rng=rng)
        return self.knowledge.attack(self, mdp, mu_expert, epsilon, expert=expert, expert_policy=expert_policy, rng=rng)

    @abstractmethod
    def _objective(
        self, poly: FlowPolytope, x: cp.Variable
    ) -> tuple[cp.Minimize | cp.Maximize, dict[str, cp.Parameter]]:
        """The objective over ``x`` and any parameters it uses."""

    def _set_parameters(self, program: OccupancyProgram, rng: np.random.Generator) -> None:
        """Give the objective's parameters their values for one solve."""

    def objective_of(self, mdp: TabularMDP, result: AttackResult) -> float:
        """This attacker's objective for ``result``'s policy in ``mdp``: its program's value
        had it been solved there (the true return, for an attacker that minimises it)."""
        return policy_return(mdp, result.policy)

    def _cache_key(self) -> tuple:
        # The solver and its options are part of the key: cvxpy warm-starts Clarabel from
        # the solver it cached on the problem, keeping every setting not passed again.
        return (type(self).__name__, self.norm, self.solver, repr(sorted(self.solver_options.items())))

    def _program(self, mdp: TabularMDP) -> OccupancyProgram:
        import cvxpy as cp

        def build() -> OccupancyProgram:
            poly = polytope(mdp)
            x = cp.Variable(poly.n_vars, nonneg=True)
            mu = cp.Parameter(mdp.n_features, name="mu_expert")
            eps = cp.Parameter(nonneg=True, name="epsilon")
            objective, extra = self._objective(poly, x)
            constraints = [poly.A @ x == poly.b, cp.norm(poly.F @ x - mu, cvxpy_norm(self.norm)) <= eps]
            return OccupancyProgram(poly, x, mu, eps, cp.Problem(objective, constraints), extra)

        return _PROGRAMS.get((mdp.fingerprint(), *self._cache_key()), build)

    def _solve(self, problem: cp.Problem) -> tuple[str, float]:
        import cvxpy as cp

        options = clarabel_options(self.solver, self.solver_options, problem.size_metrics.num_scalar_variables)
        start = time.perf_counter()
        try:
            problem.solve(solver=self.solver, **options)
        except cp.SolverError as err:
            raise SolverError(f"solver {self.solver} failed: {err}; try another `attacker.solver`") from err
        return problem.status, time.perf_counter() - start

    def closest(self, mdp: TabularMDP, mu_expert: np.ndarray) -> tuple[float, np.ndarray, str]:
        """``ε_min = min ‖F x − μ̂_E‖_p`` over the flow polytope, the policy of its minimiser
        (the policy whose features come closest to ``μ̂_E``), and the solver's status
        (``optimal``, or ``optimal_inaccurate``)."""
        import cvxpy as cp

        poly = polytope(mdp)
        x = cp.Variable(poly.n_vars, nonneg=True)
        problem = cp.Problem(
            cp.Minimize(cp.norm(poly.F @ x - mu_expert, cvxpy_norm(self.norm))), [poly.A @ x == poly.b]
        )
        status, _ = self._solve(problem)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
            raise SolverError(f"solver {self.solver} returned status {status!r} computing epsilon_min")
        return float(problem.value), policy_from_occupancy(poly.to_full(x.value)), status

    def epsilon_min(self, mdp: TabularMDP, mu_expert: np.ndarray) -> float:
        """``min ‖F x − μ̂_E‖_p`` over the flow polytope: the smallest feasible ``ε``."""
        value, _, status = self.closest(mdp, mu_expert)
        if status != "optimal":
            raise SolverError(f"solver {self.solver} returned status {status!r} computing epsilon_min")
        return value

    def _raise_if_infeasible(self, mdp: TabularMDP, mu_expert: np.ndarray, epsilon: float) -> None:
        """Raise :class:`InfeasibleBudgetError` when ``ε < ε_min`` (computed by the conic solver)."""
        eps_min = self.epsilon_min(mdp, mu_expert)
        if epsilon < eps_min:
            raise InfeasibleBudgetError(epsilon, eps_min, self.norm)

    def _solve_dual(
        self, mdp: TabularMDP, mu_expert: np.ndarray, epsilon: float, objective: np.ndarray, temperature: float
    ) -> tuple[DualSolution, float]:
        """The entropy-regularised program by its dual (:mod:`advirl.attackers.dual`), and
        the seconds it took. A certificate of infeasibility, or a dual that does not
        converge, is checked against the conic ``ε_min``."""
        start = time.perf_counter()
        try:
            solution = solve_entropy_dual(mdp, mu_expert, epsilon, objective, temperature, self.dual_gtol)
        except (InfeasibleCertificate, DualNotConverged) as err:
            self._raise_if_infeasible(mdp, mu_expert, epsilon)
            why = "certified infeasibility, which the conic epsilon_min contradicts" if not str(err) else str(err)
            raise SolverError(
                f"the entropy dual failed at epsilon={epsilon:g}: {why}; use attacker.method=conic"
            ) from None
        return solution, time.perf_counter() - start

    def _entropy_program(self, mdp: TabularMDP) -> tuple[np.ndarray, float, float]:
        """For an attacker with a dual: ``(q, τ, sign)``, the program ``max Σ γ^t x·q + τ·H``
        of :mod:`advirl.attackers.dual`, and the sign that turns its optimum into the
        attacker's reported objective."""
        raise NotImplementedError(f"{type(self).__name__} has no entropy-regularised program")

    def _attack(
        self,
        mdp: TabularMDP,
        mu_expert: np.ndarray,
        epsilon: float,
        *,
        expert_policy: np.ndarray | None,
        rng: np.random.Generator,
    ) -> AttackResult:
        if self.use_dual:
            q, tau, sign = self._entropy_program(mdp)
            solution, seconds = self._solve_dual(mdp, mu_expert, epsilon, q, tau)
            policy = solution.model.policy
            value = sign * (solution.objective_return + tau * solution.entropy)
            return make_result(
                attacker=self.name,
                mdp=mdp,
                policy=policy,
                mu_expert=mu_expert,
                epsilon=epsilon,
                norm=self.norm,
                status="optimal",
                objective=value,
                solve_time=seconds,
            )
        import cvxpy as cp

        program = self._program(mdp)
        program.mu_expert.value = mu_expert
        program.epsilon.value = epsilon
        self._set_parameters(program, rng)
        try:
            status, solve_time = self._solve(program.problem)
        except SolverError:  # interior-point solvers may fail, not certify, on an empty set
            self._raise_if_infeasible(mdp, mu_expert, epsilon)
            raise
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise InfeasibleBudgetError(epsilon, self.epsilon_min(mdp, mu_expert), self.norm)
        if status != cp.OPTIMAL:
            raise SolverError(
                f"solver {self.solver} returned status {status!r} at epsilon={epsilon:g}; "
                "try another `attacker.solver` or tighter `attacker.solver_options`"
            )
        if program.x.value is None:
            raise SolverError(f"solver {self.solver} reported {status!r} but returned no solution")
        x = program.polytope.to_full(program.x.value)
        return make_result(
            attacker=self.name,
            mdp=mdp,
            policy=policy_from_occupancy(x),
            occupancy=x,
            mu_expert=mu_expert,
            epsilon=epsilon,
            norm=self.norm,
            status=status,
            objective=program.problem.value,
            solve_time=solve_time,
        )
