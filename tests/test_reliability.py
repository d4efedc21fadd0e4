"""Reliability: the error catalogue, sweeps that lose nothing, resume, faults, and determinism."""

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_app import TIMING, _numbers, advirl, runs

REPO = Path(__file__).resolve().parents[1]
# No end-of-sweep report: tests/test_report.py checks the parent's.
FAST = ["n_demos=30", "evaluator.n_eval=10", "figures=false", "tracking.report=false"]
#: For a sweep whose subject is not its workers: its tasks in the launching process, which
#: spares two workers' imports (the tests that kill, cancel or compare workers keep them).
ONE = [*FAST, "hydra.launcher.n_jobs=1"]


def _layout(tmp_path, text):
    path = tmp_path / "map.txt"
    path.write_text(text)
    return f"env.layout={path}"


# (name, overrides, message, whether the point gets far enough to leave a FAILED run).
CATALOGUE = [
    ("unknown env", ["env=moon"], "Could not find 'env/moon'", False),
    ("unknown attacker", ["attacker=magic"], "Could not find 'attacker/magic'", False),
    ("unknown learner", ["learner=bc"], "Could not find 'learner/bc'", False),
    ("delta above 1", ["delta=1.5"], "delta=1.5: the contamination ratio must lie in [0, 1]", False),
    ("delta below 0", ["delta=-0.1"], "delta=-0.1", False),
    ("negative epsilon", ["epsilon=-1"], "epsilon=-1.0: the stealth budget must be >= 0", False),
    ("negative seed", ["seed=-1"], "seed=-1: the seed must be a non-negative integer", False),
    ("epsilon below epsilon_min", ["epsilon=0.001"], "use epsilon >=", True),
    ("epsilon below epsilon_min, random", ["attacker=random", "epsilon=0.001"], "use epsilon >=", True),
    ("no demonstrations", ["n_demos=0"], "n_demos=0: needs at least 1 demonstration", False),
    ("horizon below 1", ["env.horizon=0"], "env.horizon=0: the horizon must be >= 1", False),
    ("non-positive alpha", ["expert.alpha=0"], "expert.alpha=0.0: the soft expert's temperature must be > 0", False),
    ("grid without a map", ["env=grid"], "env.layout: no value given", False),
    ("ragged map", ["env=grid", "MAP:#####\n#S.G#\n####\n"], "layout: row 2 has 4 characters", False),
    ("map without S", ["env=grid", "MAP:#####\n#..G#\n#####\n"], "exactly one start cell 'S'", False),
    ("map without G", ["env=grid", "MAP:#####\n#S..#\n#####\n"], "at least one goal cell 'G'", False),
    ("unreachable G", ["env=grid", "MAP:#####\n#S#G#\n#####\n"], "no goal cell 'G' can be reached", False),
    ("unknown map characters", ["env=grid", "MAP:#####\n#S?G#\n#####\n"], "unknown characters ['?']", False),
    (
        "transition rows not summing to 1",
        ["hydra.searchpath=[file://TESTCONF]", "env=leaky", "trusted_targets=true"],
        "transitions: row (s=1, a=0) sums to 0.9",
        False,
    ),
    (
        "untrusted target",
        ["hydra.searchpath=[file://TESTCONF]", "env=leaky"],
        "env._target_='tests.bad_worlds.leaky' is outside the allowed packages (advirl)",
        False,
    ),
    ("unknown attack norm", ["attacker.norm=3"], "norm: must be 1, 2 or inf", False),
    ("solver failure", ["+attacker.solver_options.max_iter=1"], "solver CLARABEL returned status", True),
    (
        "learner NaN",
        ["learner.optimizer=gradient", "learner.step=plain", "learner.lr=1e300", "learner.weight_bound=inf"],
        "learner weights exploded",
        True,
    ),
    ("SQLite store without a file", ["tracking.uri=sqlite://"], "a SQLite store needs a file", False),
    (
        "unreachable tracking server",
        ["tracking.uri=http://127.0.0.1:9"],
        "tracking.uri=http://127.0.0.1:9 is unreachable",
        False,
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, overrides, message, leaves_run", CATALOGUE, ids=[row[0] for row in CATALOGUE])
def test_error_catalogue(tmp_path, name, overrides, message, leaves_run):
    args = []
    for item in overrides:
        if item.startswith("MAP:"):
            item = _layout(tmp_path, item[4:])
        args.append(item.replace("TESTCONF", str(REPO / "tests" / "conf")))
    proc = advirl(tmp_path, *FAST, *args, env={"PYTHONPATH": str(REPO)}, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    store = tmp_path / "mlruns" / "mlflow.db"
    if leaves_run:
        (run,) = runs(tmp_path)
        assert run.info.status == "FAILED" and message in run.data.tags["error"]
    else:  # rejected before any run is created, and before any compute
        assert not store.exists() or not runs(tmp_path)
        assert not (tmp_path / "mlruns" / "cache").exists()


def test_full_error_shows_the_traceback(tmp_path):
    proc = advirl(tmp_path, *FAST, "delta=2", env={"HYDRA_FULL_ERROR": "1"}, check=False)
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "delta=2.0" in proc.stderr


@pytest.mark.slow
def test_forty_job_sweep_loses_nothing(tmp_path):
    start = time.perf_counter()
    proc = advirl(tmp_path, "--multirun", *FAST, "seed=range(40)", "hydra.launcher.n_jobs=2")
    seconds = time.perf_counter() - start
    assert "locked" not in proc.stderr
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 40
    assert sorted(int(r.data.params["seed"]) for r in children) == list(range(40))
    assert all(r.info.status == "FINISHED" for r in children)
    (parent,) = [r for r in runs(tmp_path) if r.data.tags.get("advirl.sweep") == "true"]
    assert parent.data.metrics["n_finished"] == 40 and parent.data.metrics["n_jobs"] == 40
    assert parent.info.status == "FINISHED"
    print(f"40-job sweep: {seconds:.1f} s")


@pytest.mark.slow
def test_resume_runs_only_the_missing_points(tmp_path):
    advirl(tmp_path, "--multirun", *ONE, "seed=range(4)", "epsilon=1")
    advirl(tmp_path, "--multirun", *ONE, "seed=range(6)", "epsilon=1")
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 6
    assert len({r.data.tags["config_hash"] for r in children}) == 6
    second = max(
        (r for r in runs(tmp_path) if r.data.tags.get("advirl.sweep") == "true"), key=lambda r: r.info.start_time
    )
    assert second.data.metrics["n_skipped"] == 4 and second.data.metrics["n_finished"] == 2
    # skip_finished=false runs everything again.
    advirl(tmp_path, "--multirun", *ONE, "seed=range(2)", "epsilon=1", "tracking.skip_finished=false")
    assert len([r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]) == 8


@pytest.mark.slow
def test_resume_reruns_points_whose_map_changed_in_place(tmp_path):
    layout = _layout(tmp_path, "#####\n#S.G#\n#...#\n#####\n")
    sweep = ["--multirun", *ONE, "env=grid", layout, "env.horizon=6", "seed=0,1"]
    advirl(tmp_path, *sweep)
    advirl(tmp_path, *sweep)  # unchanged: both points are skipped
    (tmp_path / "map.txt").write_text("######\n#S..G#\n#....#\n######\n")
    advirl(tmp_path, *sweep)  # same path, new world: both run again
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 4 and all(r.info.status == "FINISHED" for r in children)
    parents = sorted(
        (r for r in runs(tmp_path) if r.data.tags.get("advirl.sweep") == "true"), key=lambda r: r.info.start_time
    )
    assert [(p.data.metrics["n_finished"], p.data.metrics["n_skipped"]) for p in parents] == [(2, 0), (0, 2), (2, 0)]
    # The optimum of each map by hand (T=6, −1 a floor step, +1 a step at the absorbing G):
    # G two steps away gives −2 + 4 = 2, three steps away −3 + 3 = 0.
    assert sorted({r.data.metrics["return_optimal"] for r in children}) == [0.0, 2.0]


@pytest.mark.slow
def test_failed_points_are_retried_on_resume(tmp_path):
    for _ in range(2):
        proc = advirl(tmp_path, "--multirun", *ONE, "seed=0,1", "epsilon=1,0.001", check=False)
        assert proc.returncode == 3
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert sum(r.info.status == "FINISHED" for r in children) == 2  # not re-run
    assert sum(r.info.status == "FAILED" for r in children) == 4  # failed twice


@pytest.mark.slow
def test_metrics_do_not_depend_on_workers_launcher_or_blocks(tmp_path):
    grid = ["seed=0,1", "delta=0,0.3", "epsilon=2.5"]  # two seeds a task apiece, two δ a block
    variants = {
        "one": ["hydra.launcher.n_jobs=1", "cache.enabled=false"],
        "two": ["hydra.launcher.n_jobs=2"],
        "block_tasks": ["hydra.launcher.n_jobs=2", "hydra.launcher.seeds_per_task=1"],
        "single_point_tasks": ["hydra.launcher.points_per_task=1", "cache.enabled=false"],
        "joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],  # Hydra's own: a job a point
    }
    if importlib.util.find_spec("submitit") is not None:  # the cluster extra: tasks as submitit jobs
        variants["submitit_local"] = ["hydra/launcher=submitit_local", "hydra.launcher.seeds_per_task=1"]
    for name, extra in variants.items():
        advirl(tmp_path, "--multirun", *FAST, *grid, *extra, f"tracking.experiment={name}")

    def by_point(experiment):
        children = [r for r in runs(tmp_path, experiment) if "mlflow.parentRunId" in r.data.tags]
        return {
            (r.data.params["seed"], r.data.params["delta"], r.data.params["epsilon"]): _numbers(r) for r in children
        }

    found = {name: by_point(name) for name in variants}
    assert len(found["one"]) == 4 and all(v == found["one"] for v in found.values())
    assert not TIMING & set(next(iter(found["one"].values())))


@pytest.mark.slow
def test_an_attack_that_depends_on_delta_is_one_per_delta_and_the_same_in_a_block_alone_or_cached(tmp_path):
    # One temperature, one start and one step: the subject is the blocks and the cache, not the attack's optimum.
    short = ["attacker.temperatures=[0.1]", "attacker.starts=1", "attacker.steps=1", "attacker.line_search=2"]
    grid = ["attacker=learner_aware", *short, "seed=0,1", "delta=0.1,0.4", "epsilon=5"]
    advirl(tmp_path, "--multirun", *FAST, *grid, "hydra.launcher.n_jobs=2", "tracking.experiment=blocks")
    advirl(
        tmp_path,
        "--multirun",
        *ONE,
        *grid,
        "hydra.launcher.points_per_task=1",
        "cache.enabled=false",
        "tracking.experiment=alone",
    )
    point = [*FAST, "attacker=learner_aware", *short, "seed=1", "delta=0.4", "epsilon=5"]
    advirl(tmp_path, *point, "tracking.experiment=cached")  # the first sweep's disk cache holds its attack
    advirl(tmp_path, *point[:-2], "delta=0.25", "epsilon=5", "tracking.experiment=new_delta")

    def by_point(experiment):
        return {
            (r.data.params["seed"], r.data.params["delta"]): r
            for r in runs(tmp_path, experiment)
            if "mlflow.parentRunId" in r.data.tags or experiment in ("cached", "new_delta")
        }

    blocks, alone = by_point("blocks"), by_point("alone")
    assert len(blocks) == 4
    assert {k: _numbers(r) for k, r in blocks.items()} == {k: _numbers(r) for k, r in alone.items()}
    for seed in ("0", "1"):  # each delta has its own attack, aimed at its own mixture
        low, high = blocks[(seed, "0.1")].data.metrics, blocks[(seed, "0.4")].data.metrics
        assert low["attack_expected_deployed_qclp"] != high["attack_expected_deployed_qclp"]
    (cached,) = by_point("cached").values()
    assert cached.data.metrics["cache_hit"] == 1 and _numbers(cached) == _numbers(blocks[("1", "0.4")])
    (new,) = by_point("new_delta").values()
    assert new.data.metrics["cache_hit"] == 0  # the attack of another delta is not the cached one
    resumed = advirl(tmp_path, "--multirun", *ONE, *grid, "tracking.experiment=blocks")
    assert "4 points (4 already FINISHED) in 0 tasks" in resumed.stdout + resumed.stderr


# --- faults: a worker killed, the launcher cancelled, a second sweep at once ---

MORTAL = ["hydra.searchpath=[file://TESTCONF]", "env=mortal", "trusted_packages=[tests]"]


def _sweep_runs(tmp_path, experiment="advirl"):
    found = runs(tmp_path, experiment)
    parents = sorted((r for r in found if r.data.tags.get("advirl.sweep") == "true"), key=lambda r: r.info.start_time)
    return parents, [r for r in found if "mlflow.parentRunId" in r.data.tags]


def _counts(parent):
    return {k: parent.data.metrics[f"n_{k}"] for k in ("finished", "failed", "skipped", "lost", "jobs")}


def _summary(stdout):
    """The counts the launcher's summary printed."""
    table = stdout[stdout.rindex("advirl sweep: ") :].splitlines()[1:]
    return {line.split()[0]: int(line.split()[1]) for line in table if line.split() and line.split()[1].isdigit()}


@pytest.mark.slow
def test_a_killed_worker_loses_only_the_point_it_was_computing_and_a_rerun_runs_just_those(tmp_path):
    once = tmp_path / "die-once"
    once.touch()
    # 8 seeds × 2 δ in 4 tasks of 2 seeds on 2 workers: the task of seeds 2 and 3 finishes
    # seed 2, then its worker is SIGKILLed building seed 3's world (once).
    sweep = [
        "--multirun",
        *FAST,
        *(o.replace("TESTCONF", str(REPO / "tests" / "conf")) for o in MORTAL),
        "env.dies_at=[3]",
        f"env.once={once}",
        "seed=range(8)",
        "delta=0,0.5",
        "hydra.launcher.seeds_per_task=2",
        "hydra.launcher.n_jobs=2",
    ]
    first = advirl(tmp_path, *sweep, env={"PYTHONPATH": str(REPO)}, check=False)
    assert first.returncode == 4, first.stderr[-2000:]  # some points lost
    assert not once.exists() and "Traceback" not in first.stderr
    (parent,), children = _sweep_runs(tmp_path)
    assert parent.info.status == "FAILED"
    assert _counts(parent) == dict(finished=14, failed=0, skipped=0, lost=2, jobs=16)
    assert _summary(first.stdout) == dict(finished=14, failed=0, skipped=0, lost=2)  # the same numbers
    assert all(r.info.status == "FINISHED" for r in children) and len(children) == 14
    assert sorted({int(r.data.params["seed"]) for r in children}) == [0, 1, 2, 4, 5, 6, 7]

    second = advirl(tmp_path, *sweep, env={"PYTHONPATH": str(REPO)})
    assert "16 points (14 already FINISHED) in 1 tasks" in second.stdout
    parents, children = _sweep_runs(tmp_path)
    assert parents[1].info.status == "FINISHED"
    assert _counts(parents[1]) == dict(finished=2, failed=0, skipped=14, lost=0, jobs=16)
    assert len(children) == 16 and len({r.data.tags["config_hash"] for r in children}) == 16


def _wait_for_runs(tmp_path, n, timeout=120):
    """Until the store holds ``n`` child runs (read with sqlite3: no MLflow in the way)."""
    import sqlite3

    deadline = time.monotonic() + timeout
    store = tmp_path / "mlruns" / "mlflow.db"
    while time.monotonic() < deadline:
        with contextlib.suppress(sqlite3.OperationalError):
            with contextlib.closing(sqlite3.connect(store, timeout=5)) as db:
                found = db.execute("SELECT count(*) FROM tags WHERE key = 'mlflow.parentRunId'").fetchone()[0]
            if found >= n:
                return
        time.sleep(0.1)
    raise TimeoutError(f"{n} runs in the store: not after {timeout} s")


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_cancelling_the_launcher_stops_its_tasks_and_counts_exactly(tmp_path, signum):
    # 24 points: the cancel, after 4 are stored, leaves most of them to lose and to run again.
    sweep = ["--multirun", *FAST, "seed=range(12)", "delta=0,0.5", "hydra.launcher.seeds_per_task=1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "advirl", *sweep],
        cwd=tmp_path,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    _wait_for_runs(tmp_path, 4)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err[-2000:]
    assert "Traceback" not in err
    (parent,), children = _sweep_runs(tmp_path)
    counts = _counts(parent)
    assert parent.info.status == "FAILED" and parent.data.tags["cancelled"] == signal.Signals(signum).name
    assert counts["finished"] + counts["lost"] == counts["jobs"] == 24 and counts["lost"] > 0
    assert _summary(out) == {k: counts[k] for k in ("finished", "failed", "skipped", "lost")}
    assert sum(r.info.status == "FINISHED" for r in children) == counts["finished"] == len(children)
    # The same command then runs exactly the points the cancel lost.
    again = advirl(tmp_path, *sweep)
    assert f"24 points ({counts['finished']:.0f} already FINISHED)" in again.stdout
    parents, children = _sweep_runs(tmp_path)
    assert _counts(parents[1])["finished"] == counts["lost"] and len(children) == 24


def _held_sweep(tmp_path, *extra, **popen):
    """A sweep whose first point waits for ``tmp_path / "gate"``: it runs until the test opens it."""
    sweep = [
        "--multirun",
        *ONE,
        *(o.replace("TESTCONF", str(REPO / "tests" / "conf")) for o in MORTAL),
        f"env.gate={tmp_path / 'gate'}",
        "seed=range(4)",
        "delta=0,0.5",
        *extra,
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return sweep, subprocess.Popen(
        [sys.executable, "-m", "advirl", *sweep],
        cwd=tmp_path,
        text=True,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        **popen,
    )


def _wait_for_parent(tmp_path, timeout=120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list((tmp_path / "mlruns" / "sweeps").glob("*/*/.advirl/parent.json")):
            return
        time.sleep(0.1)
    raise TimeoutError("the sweep's parent run: not created")


@pytest.mark.slow
def test_a_second_sweep_into_the_experiment_of_a_running_one_is_refused(tmp_path):
    sweep, first = _held_sweep(tmp_path)
    try:
        _wait_for_parent(tmp_path)
        second = advirl(tmp_path, *sweep, env={"PYTHONPATH": str(REPO)}, check=False)
        assert second.returncode == 1 and "Traceback" not in second.stderr
        assert "is running in experiment 'advirl': two sweeps into one experiment" in second.stderr
        advirl(tmp_path, "--multirun", *ONE, "seed=0", "tracking.experiment=other")  # another experiment: fine
    finally:
        (tmp_path / "gate").touch()
        first.communicate(timeout=300)
    assert first.returncode == 0
    parents, children = _sweep_runs(tmp_path)
    assert [p.info.status for p in parents] == ["FINISHED"] and len(children) == 8


@pytest.mark.slow
def test_a_parent_left_running_by_a_killed_launcher_is_closed_by_the_next_sweep(tmp_path):
    _, first = _held_sweep(tmp_path, start_new_session=True)
    _wait_for_parent(tmp_path)
    os.killpg(first.pid, signal.SIGKILL)  # the launcher and its workers, with no chance to close anything
    first.communicate(timeout=60)
    (stale,), _ = _sweep_runs(tmp_path)
    assert stale.info.status == "RUNNING"
    advirl(tmp_path, "--multirun", *ONE, "seed=0", "delta=0")
    parents, _ = _sweep_runs(tmp_path)
    assert parents[0].info.status == "FAILED" and "its launcher stopped" in parents[0].data.tags["error"]
    assert parents[1].info.status == "FINISHED"


@pytest.mark.slow
def test_a_launcher_error_closes_the_parent_failed_and_says_one_line(tmp_path):
    proc = advirl(
        tmp_path,
        "--multirun",
        *FAST,
        "seed=0,1",
        "hydra/launcher=ray",
        "hydra.launcher.ray.init.address=http://127.0.0.1:8265",
        check=False,
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("advirl: error:")]
    assert len(lines) == 1 and "is a dashboard URL" in lines[0]
    (parent,), children = _sweep_runs(tmp_path)
    assert parent.info.status == "FAILED" and "is a dashboard URL" in parent.data.tags["error"] and not children


@pytest.mark.parametrize("uri", ["mlruns", "file:///nowhere/mlruns", "http://127.0.0.1:9"])
def test_a_sweep_whose_store_is_unusable_stops_before_any_point_with_one_line(tmp_path, uri):
    # Hydra turns a callback's exception into a warning and launches anyway: every point
    # used to fail on the same cause, and the sweep exited 0.
    proc = advirl(tmp_path, "--multirun", *ONE, "seed=0,1", f"tracking.uri={uri}", check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("advirl: error:")]
    assert len(lines) == 1 and "the sweep cannot start" in lines[0] and uri in lines[0], proc.stderr
    assert "AdvirlLauncher" not in proc.stdout + proc.stderr and not (tmp_path / "mlruns" / "cache").exists()


def test_a_bad_value_in_a_sweep_stops_it_before_any_point_naming_the_job(tmp_path):
    proc = advirl(tmp_path, "--multirun", *ONE, "delta=0,2", "epsilon=1", check=False)
    assert proc.returncode == 1
    errors = [line for line in proc.stderr.splitlines() if line.startswith("advirl: error:")]
    assert len(errors) == 1 and errors[0].startswith("advirl: error: job 1 ("), proc.stderr
    assert "delta=2 " in errors[0] and errors[0].endswith(
        "delta=2.0: the contamination ratio must lie in [0, 1]; no point has run"
    )
    assert "Traceback" not in proc.stderr
    (parent,) = runs(tmp_path)  # the sweep's parent alone: no point ran
    assert parent.info.status == "FAILED" and "delta=2.0" in parent.data.tags["error"]


def test_a_sweeps_summary_quotes_its_failed_points_messages(tmp_path):
    proc = advirl(tmp_path, "--multirun", *ONE, "seed=0,1", "epsilon=1,0.001", check=False)
    assert proc.returncode == 3
    quoted = [line.strip() for line in proc.stdout.splitlines() if line.strip().startswith("failed (")]
    assert len(quoted) == 2 and all(q.startswith("failed (1 point): epsilon=0.001 is infeasible") for q in quoted)
    failed = [r for r in runs(tmp_path) if r.info.status == "FAILED" and "mlflow.parentRunId" in r.data.tags]
    assert sorted(q.removeprefix("failed (1 point): ") for q in quoted) == sorted(r.data.tags["error"] for r in failed)
