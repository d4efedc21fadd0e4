"""Benchmarks, each side by side in one process on the same data: medians and ratios.

    python scripts/bench.py            # full: Four Rooms T=50 attack, both learners, both worlds
    python scripts/bench.py --quick    # a short version (CI smoke test: checks agreement only)
    python scripts/bench.py --sweep    # also the end-to-end thesis grids
    python scripts/bench.py --sweep --only sweep --sweep-dir grids   # the grids alone, runs kept
    python scripts/bench.py --only learner cli                      # some benchmarks only
    python scripts/bench.py --scaling --only scaling --out docs/bench/scaling.json   # and scaling.png

(a) learner: L-BFGS vs thesis Algorithm 1 with Adam (lr 0.01), both to ‖μ̂ − μ‖∞ ≤ 1e-3.
(b) attack: the QCLP on a certified support (``attacker.method=support``) vs Clarabel on
    the whole compiled program, objective to 1e-5 and exact feasibility checked; and
    attack_build: the compiled, pruned, parametric QCLP vs a naive cvxpy build (one flow
    constraint per (t, s), no pruning, default Clarabel, rebuilt per solve).
(c) baseline: the max-entropy random baseline by its L-BFGS dual vs the exponential-cone
    program in cvxpy.
(d) sweep: wall time of a preset grid on 2 cores, with the per-point breakdown from MLflow
    and the framework overhead per point.
(e) memory: peak resident memory per worker, from the sweep's runs.
(f) cli: wall time of help and bad input (median of 5), and a single run's start-up.
(g) batch: the learner on one block of 7 δ, in lockstep (``fit_many``) vs one fit at a time;
    and start: blocks fitted from the preconditioned start (memory 80) vs the plain start
    ``ŵ = 0`` (memory 20), each relearned return within the tolerance's bound of the other's.
(h) tracking: a block of runs written in one transaction vs MLflow's client, run by run.
(j) learners: one fit of each learner member beside MaxEnt's on the same expert data (the
    time ratio member / maxent); each is checked against its own guarantee (robust: the fitted
    features on the ball's boundary or ŵ = 0 inside it; projection: within t; bayesian: finite,
    with its acceptance, split-R̂ and ESS printed, and the random-walk sampler beside HMC).
(k) learner_aware: the learner-aware attack beside the QCLP on the same expert data, per
    world, ε and δ, greedy deployment (one BLAS thread, as in a sweep's point); checked:
    its ``F`` (deployed return at the expected mixture) at or below the QCLP's, within ε.
(i) scaling: open N×N grids, seconds against T·S·A for soft VI, the learner and the attack
    (with Clarabel on the whole program while it finishes in a minute), the process's peak
    RSS so far, and the log-log figure with each curve's slope, next to the JSON.

Writes ``docs/bench/<name>.json``. Every comparison checks that both sides agree and
prints the check; the exit status is non-zero if any check fails.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import cvxpy as cp
import numpy as np

from advirl.attackers import LearnerAwareAttacker, QCLPAttacker, RandomAttacker, Victim
from advirl.attackers.kkt import PARDISO_MIN_VARS, pardiso_available
from advirl.attackers.support import MAX_ROUNDS
from advirl.data import mean_feature_counts, sample_trajectories
from advirl.envs import cliffworld, fourrooms, open_grid
from advirl.errors import SolverError
from advirl.evaluation import deploy
from advirl.learners import BayesianIRL, Learner, MaxEntIRL, ProjectionIRL, RobustMaxEntIRL
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, policy_return, soft_model, soft_value_iteration

ROOT = Path(__file__).resolve().parents[1]


def expert_features(mdp: TabularMDP, n: int = 1000, seed: int = 0) -> np.ndarray:
    expert = soft_value_iteration(mdp).policy
    return mean_feature_counts(mdp, sample_trajectories(mdp, expert, n, np.random.default_rng(seed)))


def timed(repeats: int, fn, *args, **kwargs):
    """Median wall time over ``repeats`` calls of ``fn(*args, **kwargs)``, and the last result."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn(*args, **kwargs)
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def naive_qclp(mdp: TabularMDP, mu_hat: np.ndarray, epsilon: float) -> float:
    """The straightforward cvxpy build: a constraint per (t, s), every (t, s, a), default Clarabel."""
    T, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    P = mdp.dense_transitions().reshape(S * A, S)
    x = cp.Variable((T, S * A), nonneg=True)
    constraints = []
    for s in range(S):
        constraints.append(cp.sum(x[0, s * A : (s + 1) * A]) == mdp.initial[s])
    sources = [np.flatnonzero(P[:, s]) for s in range(S)]  # (s', a') pairs that can reach s
    for t in range(1, T):
        for s in range(S):
            inflow = x[t - 1, sources[s]] @ P[sources[s], s] if len(sources[s]) else 0
            constraints.append(cp.sum(x[t, s * A : (s + 1) * A]) == inflow)
    weights = mdp.discounts[:, None, None] * np.repeat(mdp.features, A, axis=0)[None]  # (T, S·A, d)
    mu = sum(x[t] @ weights[t] for t in range(T))
    constraints.append(cp.norm(mu - mu_hat, 2) <= epsilon)
    cost = mdp.discounts[:, None] * np.repeat(mdp.reward, A)[None]
    problem = cp.Problem(cp.Minimize(cp.sum(cp.multiply(cost, x))), constraints)
    problem.solve(solver="CLARABEL")
    return float(problem.value)


def bench_learner(worlds, quick: bool) -> list[dict]:
    rows = []
    for mdp in worlds:
        mu = expert_features(mdp)
        fast_t, fast = timed(1 if quick else 5, MaxEntIRL().fit, mdp, mu)
        # Algorithm 1's gradient ascent as the reference; the quick run takes larger steps to the same tolerance.
        reference = MaxEntIRL(optimizer="gradient", step="adam", lr=0.1 if quick else 0.01, max_iter=100_000)
        ref_t, ref = timed(1, reference.fit, mdp, mu)
        r_fast, r_ref = policy_return(mdp, fast.policy), policy_return(mdp, ref.policy)
        bound = np.abs(mdp.reward_weights).sum() * (fast.gap + ref.gap)
        rows.append(
            dict(
                bench="learner",
                world=mdp.name,
                ours_s=fast_t,
                reference_s=ref_t,
                ratio=ref_t / fast_t,
                ours_iterations=fast.iterations,
                reference_iterations=ref.iterations,
                agree=bool(fast.converged and ref.converged and abs(r_fast - r_ref) <= bound),
                check=f"relearned return {r_fast:.4f} vs {r_ref:.4f} (bound {bound:.3f}), "
                f"gaps {fast.gap:.1e} / {ref.gap:.1e}",
            )
        )
    return rows


def _guarantee(learner: Learner, mdp: TabularMDP, mu: np.ndarray, fit) -> tuple[bool, str]:
    """Whether a fit meets its method's own guarantee, and what was checked."""
    if isinstance(learner, RobustMaxEntIRL):
        reached = float(np.linalg.norm(soft_model(mdp, fit.weights).features - mu, ord=learner.norm))
        inside = not np.any(fit.weights)
        # The fit stops with each coordinate of μ̂ − μ(ŵ) within tol of its optimum's.
        slack = learner.tol * mdp.n_features ** (1 / learner.norm)
        ok = fit.converged and (inside or abs(reached - learner.radius) <= slack)
        return ok, f"‖μ(ŵ) − μ̂‖ = {reached:.4f} against radius {learner.radius:g}" + (" (ŵ = 0)" if inside else "")
    if isinstance(learner, ProjectionIRL):
        reached = float(np.linalg.norm(feature_expectation(mdp, fit.deployed) - mu))
        return reached <= learner.tol + 1e-9, f"‖μ(mixture) − μ̂‖₂ = {reached:.4f} against t = {learner.tol:g}"
    if isinstance(learner, BayesianIRL):
        m = fit.metrics
        return bool(np.all(np.isfinite(fit.weights))), (
            f"{learner.sampler}: acceptance {m['acceptance']:.2f}, split-R̂ {m['rhat']:.3g}, ESS {m['ess']:.1f} "
            f"({m['ess'] / fit.seconds:.2f} a second)"
        )
    return fit.converged, f"gap {fit.gap:.1e}"


def bench_learners(worlds, quick: bool) -> list[dict]:
    rows = []
    for mdp in worlds:
        demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 1000, np.random.default_rng(0))
        mu = mean_feature_counts(mdp, demos)
        base_t, _ = timed(1 if quick else 3, MaxEntIRL().fit, mdp, mu)
        short = dict(samples=30, warmup=30) if quick else {}
        members: list[tuple[str, Learner]] = [
            ("maxent", MaxEntIRL()),
            ("robust_maxent_r0.5", RobustMaxEntIRL(radius=0.5)),
            ("robust_maxent_r2", RobustMaxEntIRL(radius=2.0)),
            ("robust_maxent_r2_linf", RobustMaxEntIRL(radius=2.0, norm="inf")),
            ("robust_maxent_r2_l1", RobustMaxEntIRL(radius=2.0, norm=1)),
            ("projection", ProjectionIRL()),
            ("bayesian", BayesianIRL(**short)),
            ("bayesian_mh", BayesianIRL(sampler="mh", **(short or dict(samples=3000, warmup=3000)))),
        ]
        for name, learner in members:
            seconds, fit = timed(1, learner.fit, mdp, mu, demos)
            policy = fit.deployed if fit.deployed is not None else deploy(mdp, fit.reward)
            agree, check = _guarantee(learner, mdp, mu, fit)
            rows.append(
                dict(
                    bench="learners",
                    world=mdp.name,
                    learner=name,
                    seconds=seconds,
                    maxent_s=base_t,
                    times_maxent=seconds / base_t,
                    return_deployed=policy_return(mdp, policy),
                    agree=agree,
                    check=check,
                )
            )
    return rows


def bench_learner_aware(worlds, epsilons_by_world, deltas, quick: bool) -> list[dict]:
    from advirl.attackers.learner_aware import expected_deployed_return
    from advirl.experiment import single_threaded_blas

    rows = []
    for mdp in worlds:
        mu = expert_features(mdp)
        qclp = QCLPAttacker()
        # Compile the linear steps' program once, as a sweep worker does (small worlds only).
        LearnerAwareAttacker().linear_step(mdp, mdp.reward, mu, epsilons_by_world[mdp.name][-1])
        for eps in epsilons_by_world[mdp.name]:
            with single_threaded_blas():
                qclp_t, start = timed(1 if quick else 3, qclp.attack, mdp, mu, eps)
            for delta in deltas:
                victim = Victim(delta, MaxEntIRL(), "greedy")
                with single_threaded_blas():
                    seconds, found = timed(
                        1, LearnerAwareAttacker().attack, mdp, mu, eps, victim=victim, rng=np.random.default_rng(0)
                    )
                # Both scored here, by the victim's fit to the expected mixture of each policy.
                f = expected_deployed_return(mdp, mu, found.policy, victim)
                f_qclp = expected_deployed_return(mdp, mu, start.policy, victim)
                feasible = found.distance <= eps * (1 + 1e-6)
                rows.append(
                    dict(
                        bench="learner_aware",
                        world=mdp.name,
                        epsilon=eps,
                        delta=delta,
                        seconds=seconds,
                        qclp_s=qclp_t,
                        times_qclp=seconds / qclp_t,
                        f=f,
                        f_qclp=f_qclp,
                        fits=found.diagnostics["attack_fits"],
                        agree=bool(f <= f_qclp and feasible),
                        check=f"F {f:.3f} vs the QCLP's {f_qclp:.3f}; distance/epsilon - 1 = "
                        f"{found.distance / eps - 1:+.1e}",
                    )
                )
    return rows


#: The δ of the thesis grids: one block of points, whose fits a sweep runs in one batch.
DELTAS = (0, 0.1, 0.15, 0.25, 0.3, 0.4, 0.5)


def one_at_a_time(learner: MaxEntIRL, mdp: TabularMDP, mus: np.ndarray) -> list:
    return [learner.fit(mdp, mu) for mu in mus]


def bench_batch(worlds, quick: bool) -> list[dict]:
    """The learner on one block (the 7 δ of a random-attack point): ``fit_many`` in lockstep
    vs 7 fits one after the other; agreement is bit for bit."""
    from advirl.experiment import _mixture, demonstrations, single_threaded_blas

    rows = []
    for mdp in worlds:
        demos = demonstrations(mdp, RandomAttacker(), 5.0, 1000, 0)
        mus = np.stack([mean_feature_counts(mdp, _mixture(demos, delta, 0)[0]) for delta in DELTAS])
        learner = MaxEntIRL()
        with single_threaded_blas():
            ours_t, together = timed(1 if quick else 3, learner.fit_many, mdp, mus)
            ref_t, alone = timed(1 if quick else 3, one_at_a_time, learner, mdp, mus)
        same = all(
            np.array_equal(a.weights, b.weights) and a.iterations == b.iterations
            for a, b in zip(together, alone, strict=True)
        )
        rows.append(
            dict(
                bench="batch",
                world=mdp.name,
                points=len(mus),
                ours_s_per_point=ours_t / len(mus),
                reference_s_per_point=ref_t / len(mus),
                ratio=ref_t / ours_t,
                agree=same,
                check=f"weights bit for bit equal: {same}; iterations {[f.iterations for f in together]}",
            )
        )
    return rows


def bench_start(worlds, quick: bool) -> list[dict]:
    """Blocks of 7 δ (the random and the QCLP attacker at two ε, seeds 0-1) fitted in
    lockstep from the preconditioned start against the plain start. The relearned return
    is ``w*·μ(π)`` with one-hot features, so two fits whose features lie within their
    gaps of μ̂ return within ``‖w*‖₁·(gap + gap')`` of each other; that is the check."""
    from advirl.experiment import _mixture, demonstrations, single_threaded_blas

    plain = MaxEntIRL(lbfgs_memory=20, precondition=False)
    rows = []
    for mdp in worlds:
        attacks = [(RandomAttacker(), 10.0), (QCLPAttacker(), 5.0), (QCLPAttacker(), 30.0)]
        seeds = [0] if quick else [0, 1]
        ours_t = ref_t = 0.0
        worst, evaluations, fits = 0.0, [0, 0], 0
        for (attacker, epsilon), seed in [(a, s) for a in attacks[: 1 if quick else 3] for s in seeds]:
            demos = demonstrations(mdp, attacker, epsilon, 1000, seed)
            mus = np.stack([mean_feature_counts(mdp, _mixture(demos, delta, seed)[0]) for delta in DELTAS])
            with single_threaded_blas():
                t, ours = timed(1, MaxEntIRL().fit_many, mdp, mus)
                t_ref, ref = timed(1, plain.fit_many, mdp, mus)
            ours_t, ref_t, fits = ours_t + t, ref_t + t_ref, fits + len(mus)
            for a, b in zip(ours, ref, strict=True):
                bound = np.abs(mdp.reward_weights).sum() * (a.gap + b.gap)
                slack = abs(policy_return(mdp, a.policy) - policy_return(mdp, b.policy)) / bound
                worst = max(worst, slack if a.converged and b.converged else np.inf)
                evaluations = [evaluations[0] + a.iterations, evaluations[1] + b.iterations]
        rows.append(
            dict(
                bench="start",
                world=mdp.name,
                points=fits,
                ours_s_per_point=ours_t / fits,
                reference_s_per_point=ref_t / fits,
                ratio=ref_t / ours_t,
                ours_iterations=evaluations[0] / fits,
                reference_iterations=evaluations[1] / fits,
                agree=bool(worst <= 1.0),
                check=f"all converged, |Δ relearned return| at most {worst:.2f} of its bound",
            )
        )
    return rows


def bench_tracking(runs: int) -> list[dict]:
    """Writing a block of runs (45 params, 30 metrics, 3 artifacts each) to SQLite: one
    transaction of the direct writer vs MLflow's client, run by run."""
    from advirl import tracking
    from advirl.run_store import RunRecord, RunStore

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp, "staged")  # a point's artifacts before they are written
        (folder / "figures").mkdir(parents=True)
        (folder / "config.yaml").write_text("key: value\n" * 40)
        (folder / "figures" / "compact.png").write_bytes(bytes(3000))
        (folder / "figures" / "point.npz").write_bytes(bytes(20000))
        times, seen = {}, {}
        for direct in (True, False):
            uri = tracking.resolve_uri(f"sqlite:///{tmp}/{direct}.db", Path(tmp), create=True)
            writer = RunStore(uri)
            writer.direct = direct
            experiment = tracking.experiment_id(writer.client, "bench", uri)
            records = [
                RunRecord(
                    experiment,
                    f"run-{i}",
                    0,
                    1,
                    "FINISHED",
                    {"config_hash": str(i)},
                    {f"p{k}": str(k * i) for k in range(45)},
                    {f"m{k}": k / (i + 1) for k in range(30)},
                    folder,
                )
                for i in range(runs)
            ]
            start = time.perf_counter()
            for block in range(0, runs, 7):
                writer.write(records[block : block + 7])
            times[direct] = (time.perf_counter() - start) / runs
            found = writer.client.search_runs([experiment], max_results=runs + 1)
            seen[direct] = sorted(
                (r.info.run_name, sorted(r.data.params.items()), sorted(r.data.metrics.items())) for r in found
            )
    same = seen[True] == seen[False] and len(seen[True]) == runs
    return [
        dict(
            bench="tracking",
            runs=runs,
            ours_s_per_run=times[True],
            reference_s_per_run=times[False],
            ratio=times[False] / times[True],
            agree=same,
            check=f"{runs} runs each way, the same params and metrics through search_runs: {same}",
        )
    ]


def bench_attack(mdp: TabularMDP, epsilons, quick: bool) -> list[dict]:
    """The QCLP on a certified support (``method=support``, what ``auto`` picks in Four
    Rooms) against Clarabel on the whole compiled program, at every ε."""
    mu = expert_features(mdp)
    ours, whole = QCLPAttacker(method="support"), QCLPAttacker(method="conic")
    whole.attack(mdp, mu, epsilons[0])  # compiles the program once, as a sweep worker does
    rows = []
    for eps in epsilons:
        ours_t, fast = timed(1 if quick else 3, ours.attack, mdp, mu, eps)
        ref_t, ref = timed(1, whole.attack, mdp, mu, eps)
        rel = abs(fast.objective - ref.objective) / max(abs(ref.objective), 1e-12)
        feasible = fast.distance <= eps * (1 + 1e-6)
        rows.append(
            dict(
                bench="attack",
                world=mdp.name,
                epsilon=eps,
                ours_s=ours_t,
                reference_s=ref_t,
                ratio=ref_t / ours_t,
                status=fast.status,
                agree=bool(rel <= 1e-5 and feasible),
                check=f"optimum {fast.objective:.6f} ({fast.status}) vs whole program {ref.objective:.6f} "
                f"(relative difference {rel:.1e}); distance/epsilon - 1 = {fast.distance / eps - 1:+.1e}",
            )
        )
    return rows


def bench_attack_build(mdp: TabularMDP, epsilon: float, quick: bool) -> list[dict]:
    """The compiled, pruned, parametric whole program against a naive cvxpy build."""
    mu = expert_features(mdp)
    whole = QCLPAttacker(method="conic")
    start = time.perf_counter()
    whole.attack(mdp, mu, epsilon)
    compile_and_first = time.perf_counter() - start
    compiled_t, compiled = timed(1 if quick else 3, whole.attack, mdp, mu, epsilon)
    naive_t, naive = timed(1, naive_qclp, mdp, mu, epsilon)
    rel = abs(compiled.objective - naive) / max(abs(naive), 1e-12)
    return [
        dict(
            bench="attack_build",
            world=mdp.name,
            epsilon=epsilon,
            ours_s=compiled_t,
            reference_s=naive_t,
            ratio=naive_t / compiled_t,
            first_solve_with_compile_s=compile_and_first,
            agree=bool(rel <= 1e-4),
            check=f"optimum {compiled.objective:.6f} vs naive build {naive:.6f} (relative difference {rel:.1e})",
        )
    ]


def bench_baseline(worlds, epsilons_by_world, quick: bool) -> list[dict]:
    rows = []
    for mdp in worlds:
        mu = expert_features(mdp)
        # The reference keeps Clarabel's default KKT solver: with QDLDL the Four Rooms
        # exponential-cone program ends "optimal_inaccurate" already at ε = 1.
        dual = RandomAttacker(method="dual")
        conic = RandomAttacker(method="conic", solver_options={"direct_solve_method": "faer"})
        for eps in epsilons_by_world[mdp.name]:
            ours_t, ours = timed(1 if quick else 3, dual.attack, mdp, mu, eps)
            row = dict(bench="baseline", world=mdp.name, epsilon=eps, ours_s=ours_t)
            start = time.perf_counter()
            try:
                ref = conic.attack(mdp, mu, eps)
            except SolverError as err:
                row |= dict(
                    reference_s=time.perf_counter() - start,
                    ratio=float("nan"),
                    agree=False,
                    check=f"the conic reference failed: {err}",
                )
            else:
                ref_t = time.perf_counter() - start
                rel = abs(ours.objective - ref.objective) / max(abs(ref.objective), 1e-12)
                check = f"causal entropy {ours.objective:.6f} vs {ref.objective:.6f} (rel. diff {rel:.1e})"
                row |= dict(reference_s=ref_t, ratio=ref_t / ours_t, agree=bool(rel <= 1e-4), check=check)
            rows.append(row)
    return rows


def bench_sweep(preset: str, folder: Path | None = None, overrides: tuple[str, ...] = ()) -> list[dict]:
    """Run a preset grid end to end (the end-of-sweep report included, unless ``overrides``
    turn it off) in ``folder`` (a scratch directory by default), and read the per-point
    breakdown back from MLflow.

    The framework overhead per point is the core-seconds the sweep used per point minus the
    point's own maths (``time_point``, the attack included, counted once per block).
    """
    import mlflow

    with tempfile.TemporaryDirectory() as tmp:
        where = folder or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "advirl", "--multirun", f"+experiment={preset}", *overrides],
            cwd=where,
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-2000:])
        mlflow.set_tracking_uri(f"sqlite:///{where}/mlruns/mlflow.db")
        df = mlflow.search_runs(experiment_names=[preset])
        parent = df[df["tags.advirl.sweep"] == "true"].sort_values("start_time").run_id.iloc[-1]
        jobs = df[df["tags.mlflow.parentRunId"] == parent]  # this sweep's, if the folder held others
        duration = (jobs.end_time - jobs.start_time).dt.total_seconds()
        point, figures = jobs["metrics.time_point"], jobs["metrics.time_figures"]
        # Each attack is solved once for its (seed, ε, attacker) and logged on each of its δ.
        attacks = jobs.groupby(["params.seed", "params.epsilon", "tags.attacker"])["metrics.attack_solve_time"].first()
        workers = 2
        row = dict(
            bench="sweep",
            preset=preset,
            jobs=len(jobs),
            wall_s=wall,
            finished=int((jobs.status == "FINISHED").sum()),
            points_per_s=len(jobs) / wall,
            core_s_per_point=workers * wall / len(jobs),
            overhead_s_per_point=(workers * wall - point.sum()) / len(jobs),
            median_job_s=float(duration.median()),
            median_point_s=float(point.median()),
            mean_point_s=float(point.mean()),
            median_learner_s=float(jobs["metrics.learner_seconds"].median()),
            median_attack_s=float(jobs["metrics.attack_solve_time"].median()),
            attack_s_per_point=float(attacks.sum()) / len(jobs),
            learner_s_per_point=float(jobs["metrics.learner_seconds"].mean()),
            median_figures_s=float(figures.median()),
            cache_hit_share=float(jobs["metrics.cache_hit"].mean()),
            peak_rss_mb=float(jobs["metrics.peak_rss_mb"].max()),
        )
        row["agree"] = row["finished"] == row["jobs"]
        row["check"] = f"{row['finished']}/{row['jobs']} jobs FINISHED"
    return [row]


def new_peak_rss() -> None:
    """Start this process's peak resident memory afresh (Linux: writing 5 to clear_refs resets VmHWM)."""
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def peak_rss_gb() -> float:
    """This process's peak resident memory since :func:`new_peak_rss` (Linux), else since it started."""
    with contextlib.suppress(OSError, StopIteration):
        status = Path("/proc/self/status").read_text().splitlines()
        return int(next(line for line in status if line.startswith("VmHWM:")).split()[1]) / 2**20  # kB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: KiB


#: Seconds Clarabel may spend on the whole program in the scaling bench.
WHOLE_PROGRAM_LIMIT_S = 60.0


def bench_scaling(sizes: list[int], epsilon: float = 5.0) -> list[dict]:
    """Open N×N grids (T = 2N, as in issue 17's table; 1000 expert demonstrations): soft value iteration, one
    learner fit on the expert's features, and the attack on a certified support, against
    Clarabel on the whole program where it finishes within ``WHOLE_PROGRAM_LIMIT_S``."""
    from advirl.attackers.base import polytope
    from advirl.attackers.support import solve_on_support

    rows = []
    out_of_time = False
    for size in sizes:
        new_peak_rss()
        mdp = open_grid(size, horizon=2 * size)
        mu = expert_features(mdp)
        vi_t, _ = timed(3, soft_value_iteration, mdp)
        learner_t, fit = timed(1, MaxEntIRL().fit, mdp.without_reward(), mu)
        poly = polytope(mdp)
        start = time.perf_counter()
        found = solve_on_support(mdp, poly, mu, epsilon, "CLARABEL", {})
        attack_t = time.perf_counter() - start
        row = dict(
            bench="scaling",
            world=mdp.name,
            size=size,
            T_S_A=mdp.horizon * mdp.n_states * mdp.n_actions,
            variables=poly.n_vars,
            soft_vi_s=vi_t,
            learner_s=learner_t,
            learner_iterations=fit.iterations,
            learner_converged=fit.converged,
            attack_s=attack_t,
            attack_gap=float("nan") if found is None else found.objective - found.lower_bound,
            attack_rounds=0 if found is None else found.rounds,
        )
        row["peak_rss_gb"] = peak_rss_gb()  # the world, the learner and the attack
        new_peak_rss()
        whole = QCLPAttacker(method="conic", solver_options={"time_limit": WHOLE_PROGRAM_LIMIT_S})
        start = time.perf_counter()
        tried = not out_of_time
        why = "not run (a smaller one did not finish)"
        try:
            reference = whole.attack(mdp, mu, epsilon).objective if tried else None
        except SolverError:
            reference, why = None, f"did not finish in {WHOLE_PROGRAM_LIMIT_S:g} s"
        except MemoryError:  # cvxpy's compilation of a world this large (N = 100 asks for 301 GiB)
            reference, why = None, "ran out of memory in cvxpy's compilation"
        out_of_time = reference is None  # a larger world would not finish either
        row["reference_s"] = time.perf_counter() - start if reference is not None else float("nan")
        if found is None:
            row |= dict(agree=False, check=f"no certificate within the support method's rounds ({attack_t:.1f} s)")
        elif reference is None:
            check = f"certified gap {row['attack_gap']:.1e}; Clarabel on the whole program {why}"
            row |= dict(agree=True, check=check)
        else:
            rel = abs(found.objective - reference) / max(abs(reference), 1e-12)
            check = f"optimum {found.objective:.6f} vs whole program {reference:.6f} (relative difference {rel:.1e})"
            row |= dict(agree=bool(rel <= 1e-5), check=f"{check}, certified gap {row['attack_gap']:.1e}")
        row["reference_peak_rss_gb"] = peak_rss_gb() if tried else float("nan")
        rows.append(row)
    return rows


def scaling_figure(rows: list[dict], path: Path) -> None:
    """Seconds against T·S·A on log-log axes, each curve labelled with its fitted slope."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    size = np.array([r["T_S_A"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for key, label in [
        ("attack_s", "attack, support method"),
        ("reference_s", "attack, Clarabel on the whole program"),
        ("learner_s", "learner, one fit"),
        ("soft_vi_s", "soft value iteration"),
    ]:
        seconds = np.array([r[key] for r in rows], dtype=float)
        ok = np.isfinite(seconds) & (seconds > 0)
        if ok.sum() < 2:
            continue
        slope = np.polyfit(np.log(size[ok]), np.log(seconds[ok]), 1)[0]
        (line,) = ax.loglog(size[ok], seconds[ok], "o-", label=f"{label} (slope {slope:.2f})")
        if key == "attack_s":  # hollow where no certificate came (a sweep would solve the whole program)
            open_ = ok & ~np.isfinite([r["attack_gap"] for r in rows])
            if open_.any():
                ax.loglog(
                    size[open_],
                    seconds[open_],
                    "o",
                    mfc="white",
                    color=line.get_color(),
                    label=f"  … hollow: no certificate in {MAX_ROUNDS} rounds",
                )
    ax.set_xlabel("T·S·A (occupancy variables before pruning)")
    ax.set_ylabel("seconds")
    ax.set_title("Open N×N grids, T = 2N, ε = 5")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


#: Commands that must answer fast (issue: fast feedback), and the exit status each should give.
CLI = [(["--help"], 0), (["--cfg", "job"], 0), (["delt=0.2"], 1), (["env=moon"], 1), (["delta=1.5"], 1)]


def bench_cli(repeats: int = 5) -> list[dict]:
    """Wall time of whole processes answering help and bad input (median of ``repeats``),
    and, for a full single run, the seconds from process start to the point's first work."""
    import mlflow

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for args, code in CLI:
            times, codes = [], set()
            for _ in range(repeats):
                start = time.perf_counter()
                proc = subprocess.run([sys.executable, "-m", "advirl", *args], cwd=tmp, capture_output=True)
                times.append(time.perf_counter() - start)
                codes.add(proc.returncode)
            rows.append(
                dict(
                    bench="cli",
                    command=" ".join(args),
                    median_s=statistics.median(times),
                    agree=codes == {code},
                    check=f"exit status {sorted(codes)}, expected {code}",
                )
            )
        starts = []
        for _ in range(repeats):
            subprocess.run([sys.executable, "-m", "advirl", "figures=false"], cwd=tmp, capture_output=True, check=True)
            mlflow.set_tracking_uri(f"sqlite:///{tmp}/mlruns/mlflow.db")
            last = mlflow.search_runs(experiment_names=["advirl"], max_results=1, order_by=["start_time DESC"])
            starts.append(float(last["metrics.time_startup"].iloc[0]))
        rows.append(
            dict(
                bench="cli",
                command="figures=false (to first work)",
                median_s=statistics.median(starts),
                agree=True,
                check="time_startup of the run, from /proc",
            )
        )
    return rows


def bench_compose(n: int = 50) -> list[dict]:
    """Hydra's per-job composition cost (the basic sweeper composes every job twice, in the main process)."""
    from hydra import compose, initialize_config_dir

    from advirl.app import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        compose("config", return_hydra_config=True)
        start = time.perf_counter()
        composed = [
            compose("config", overrides=[f"seed={i}", "attacker=random"], return_hydra_config=True) for i in range(n)
        ]
        per = (time.perf_counter() - start) / n
    applied = sum(c.seed == i and c.attacker._target_.endswith("RandomAttacker") for i, c in enumerate(composed))
    return [
        dict(
            bench="compose",
            per_job_s=per,
            agree=applied == n,
            check=f"{applied}/{n} compositions carry their overrides",
        )
    ]


def print_table(rows: list[dict]) -> None:
    for row in rows:
        head = " ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in row.items()
            if k not in ("check", "agree")
        )
        print(f"{'OK ' if row['agree'] else 'BAD'} {head}\n     {row['check']}")


#: Open-grid sizes N of the scaling bench. ``--sizes … 100`` (10⁴ states, 4M variables) adds
#: about 15 minutes: its attack certified in 815 s.
SCALING_SIZES = [8, 16, 24, 32, 48, 64]
#: The ε of the thesis grids (Four Rooms).
THESIS_EPSILONS = [1.0, 2.5, 5.0, 10.0, 20.0, 30.0]
BENCHES = (
    "learner",
    "learners",
    "learner_aware",
    "batch",
    "start",
    "attack",
    "baseline",
    "compose",
    "tracking",
    "cli",
    "scaling",
    "sweep",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small cases, one repeat")
    parser.add_argument("--sweep", action="store_true", help="also run the thesis grids end to end")
    parser.add_argument("--scaling", action="store_true", help="also time open grids up to N = 64 (and its figure)")
    parser.add_argument("--sizes", nargs="+", type=int, default=SCALING_SIZES, help="the open grids' N for --scaling")
    parser.add_argument("--out", type=Path, default=None, help="JSON path (default docs/bench/<full|quick>.json)")
    parser.add_argument("--sweep-dir", type=Path, default=None, help="keep the grids' runs here (default: scratch)")
    parser.add_argument("--only", nargs="+", choices=BENCHES, help="run only these benchmarks")
    args = parser.parse_args()

    cliff = cliffworld()
    rooms = fourrooms(horizon=10) if args.quick else fourrooms()
    only = set(args.only or BENCHES)
    rows: list[dict] = []
    if "learner" in only:
        rows += bench_learner([cliff] if args.quick else [cliff, rooms], args.quick)
    if "learners" in only:
        rows += bench_learners([cliff] if args.quick else [cliff, rooms], args.quick)
    if "learner_aware" in only:
        epsilons = {cliff.name: [1.0, 5.0, 10.0], rooms.name: [1.0, 5.0, 20.0]}
        worlds = [cliff] if args.quick else [cliff, rooms]
        rows += bench_learner_aware(worlds, epsilons, [0.1] if args.quick else [0.1, 0.25], args.quick)
    if "batch" in only:
        rows += bench_batch([cliff] if args.quick else [cliff, rooms], args.quick)
    if "start" in only:
        rows += bench_start([cliff] if args.quick else [cliff, rooms], args.quick)
    if "attack" in only:
        rows += bench_attack(cliff if args.quick else rooms, [1.0, 5.0] if args.quick else THESIS_EPSILONS, args.quick)
        rows += bench_attack_build(cliff if args.quick else rooms, 5.0, args.quick)
    if "baseline" in only:
        rows += bench_baseline([cliff, rooms], {"cliffworld": [1.0, 5.0], rooms.name: [0.5, 1.0]}, args.quick)
    if "compose" in only:
        rows += bench_compose(10 if args.quick else 50)
    if "tracking" in only:
        rows += bench_tracking(14 if args.quick else 140)
    if "cli" in only:
        rows += bench_cli(1 if args.quick else 5)
    if (args.scaling or args.quick) and "scaling" in only:
        rows += bench_scaling([4, 6] if args.quick else args.sizes)
    if (args.sweep or args.quick) and "sweep" in only:
        for preset in ["smoke"] if args.quick else ["thesis_cliffworld", "thesis_fourrooms"]:
            # The quick run checks the sweep (CliffWorld's 8 points), not its report (tests/test_report.py draws that).
            quick = ("tracking.report=false", "env=cliffworld") if args.quick else ()
            rows += bench_sweep(preset, args.sweep_dir and args.sweep_dir / preset, quick)
    print_table(rows)
    out = args.out or ROOT / "docs" / "bench" / ("quick.json" if args.quick else "full.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    machine = dict(
        cpus=os.cpu_count(),
        python=platform.python_version(),
        platform=platform.platform(),
        cvxpy=cp.__version__,
        numpy=np.__version__,
        clarabel=metadata.version("clarabel"),
        kkt=f"Pardiso (mkl {metadata.version('mkl')}) from {PARDISO_MIN_VARS} variables, else QDLDL"
        if pardiso_available()
        else "QDLDL",
    )
    out.write_text(json.dumps(dict(machine=machine, quick=args.quick, rows=rows), indent=2))
    scaling = [r for r in rows if r["bench"] == "scaling"]
    if scaling:
        scaling_figure(scaling, out.with_suffix(".png"))
    print(f"wrote {out}")
    sys.exit(0 if all(r["agree"] for r in rows) else 1)


if __name__ == "__main__":
    main()
