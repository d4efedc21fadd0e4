"""Sweeps on a real single-node SLURM cluster into the MLflow server: a sweep, scancel of a
running task, the server dying mid-sweep, SIGTERM of the launcher, and a launcher error.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from tests.background import SAYS_DOWN, Sweep, summary
from tests.cluster import services
from tests.cluster.fixtures import GRID, check_lost_then_resumed, check_sweep, parents_and_children, sweep
from tests.shared import shared

pytestmark = pytest.mark.cluster

#: 8 points for the fault tests: 2 δ × 4 seeds.
SMALL = ["delta=0,0.5", "seed=range(4)"]


@shared
def slurm(tracker):
    with services.slurm_cluster() as env:
        yield env | {k: tracker.env[k] for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")}


def _running_jobs(env) -> list[str]:
    out = subprocess.run(["squeue", "-h", "-r", "-t", "R", "-o", "%i"], capture_output=True, text=True, env=env)
    return out.stdout.split()


def _queued_jobs(env) -> list[str]:
    out = subprocess.run(["squeue", "-h", "-r", "-o", "%i"], capture_output=True, text=True, env=env)
    return out.stdout.split()


def _finished(uri: str, experiment: str) -> int:
    try:
        return sum(r.info.status == "FINISHED" for r in parents_and_children(uri, experiment)[2])
    except AttributeError:  # the experiment does not exist yet
        return 0


def _children(uri: str, experiment: str) -> int:
    try:
        return len(parents_and_children(uri, experiment)[2])
    except AttributeError:  # the experiment does not exist yet
        return 0


def test_slurm_sweep_into_the_server(server, slurm, tmp_path):
    sweep(tmp_path, server, "slurm", *GRID, "hydra/launcher=slurm", "hydra.launcher.seeds_per_task=1", env=slurm)
    check_sweep(server, "slurm", 8)


def test_scancel_stops_a_running_slurm_task_mid_way_and_a_rerun_runs_just_its_points(server, slurm, tmp_path):
    # One task of 4 seeds × 2 δ: seeds 0 and 1 finish (their runs in the store), then the task
    # waits at seed 2 for a gate that never opens; scancel must stop it within KillWait (5 s),
    # its finished points counted, the rest lost.
    gate = tmp_path / "gate"
    conf = services.ROOT / "tests" / "conf"
    args = (
        tmp_path,
        server,
        "slurm-cancel",
        "delta=0,0.5",
        "seed=range(4)",
        "hydra/launcher=slurm",
        "hydra.launcher.seeds_per_task=4",
        f"hydra.searchpath=[file://{conf}]",
        "env=mortal",
        "trusted_packages=[tests]",
        f"env.gate={gate}",
        "env.gate_at=[2]",
    )
    env = slurm | {"PYTHONPATH": str(services.ROOT)}
    first = sweep(*args, env=env, background=True)
    services.wait_for(lambda: _children(server, "slurm-cancel") >= 4, "seeds 0 and 1 in the store", timeout=180)
    (job,) = _running_jobs(slurm)
    subprocess.run(["scancel", job], check=True, env=slurm)
    cancelled = time.monotonic()
    services.wait_for(lambda: job not in _queued_jobs(slurm), "the cancelled task to leave the queue", timeout=30)
    assert time.monotonic() - cancelled < 5, "the task outlived KillWait: SLURM had to SIGKILL it"
    gate.touch()
    rerun = check_lost_then_resumed(
        server,
        "slurm-cancel",
        first,
        lambda: sweep(*args, env=env),
        points=8,
        cause="lost: its task was cancelled (SIGTERM)",
    )
    assert "8 points (4 already FINISHED) in 1 tasks" in rerun.stdout
    # Nothing left to run: no task is submitted at all.
    again = sweep(*args, env=env)
    assert "8 points (8 already FINISHED) in 0 tasks" in again.stdout


def test_a_slurm_sweep_whose_server_dies_exits_4_and_a_rerun_completes_it(tracker, slurm, tmp_path):
    # Seeds 0 and 1 written, seeds 2 and 3 held at a gate; the server's process group is
    # killed; the held points cannot write, their tasks give up after tracking.outage (4 s)
    # instead of hanging to SLURM's time limit, and the launcher collects them and exits 4.
    gate = tmp_path / "gate"
    conf = services.ROOT / "tests" / "conf"
    args = [*SMALL, "hydra/launcher=slurm", "hydra.launcher.seeds_per_task=1", f"hydra.searchpath=[file://{conf}]"]
    args += ["env=mortal", "trusted_packages=[tests]", f"env.gate={gate}", "env.gate_at=[2,3]"]
    args += [f"tracking.uri={tracker.uri}"]
    args += ["tracking.experiment=slurm-outage", "tracking.report=false", "hydra.job.chdir=false"]
    env = slurm | {"PYTHONPATH": str(services.ROOT)}
    first = Sweep(tmp_path, *args, "tracking.outage=4", env=env)
    services.wait_for(lambda: _finished(tracker.uri, "slurm-outage") >= 4, "seeds 0 and 1 written", timeout=180)
    record = json.loads((tracker.root / "server.json").read_text())
    os.killpg(record["pid"], signal.SIGKILL)
    killed = time.monotonic()
    try:
        assert first.said(SAYS_DOWN, timeout=30) - killed < 10
        gate.touch()
        code, out = first.end(timeout=180)
        assert code == 4, out[-3000:]
        assert time.monotonic() - killed < 120, "a task waited for the scheduler's limit"
        assert summary(out) == {"finished": 4, "failed": 0, "skipped": 0, "lost": 4}, out[-2000:]
        assert "could not be closed with its counts" in out
        services.wait_for(lambda: not _queued_jobs(slurm), "every task of the sweep to leave the queue", timeout=60)
    finally:
        restarted = tracker.script("start", "--auth")
        assert restarted.returncode == 0, restarted.stderr
    again = Sweep(tmp_path, *args, env=env)
    code, out = again.end(timeout=300)
    assert code == 0 and "8 points (4 already FINISHED)" in out, out[-3000:]
    _, (dead, rerun), children = parents_and_children(tracker.uri, "slurm-outage")
    assert dead.info.status == "FAILED" and rerun.info.status == "FINISHED"
    assert (dead.data.metrics["n_finished"], dead.data.metrics["n_lost"], dead.data.metrics["n_jobs"]) == (4, 4, 8)
    assert (rerun.data.metrics["n_skipped"], rerun.data.metrics["n_finished"]) == (4, 4)
    assert len({r.data.tags["config_hash"] for r in children if r.info.status == "FINISHED"}) == 8
    services.wait_for(lambda: not _queued_jobs(slurm), "the re-run's tasks to leave the queue", timeout=60)


def test_sigterm_of_the_launcher_cancels_its_slurm_tasks(server, slurm, tmp_path):
    gate = tmp_path / "gate"  # never opened: each task waits at its first point
    conf = services.ROOT / "tests" / "conf"
    args = (
        tmp_path,
        server,
        "slurm-sigterm",
        "delta=0,0.5",
        "seed=range(4)",
        "hydra/launcher=slurm",
        "hydra.launcher.seeds_per_task=1",
        f"hydra.searchpath=[file://{conf}]",
        "env=mortal",
        "trusted_packages=[tests]",
        f"env.gate={gate}",
    )
    services.wait_for(lambda: not _queued_jobs(slurm), "an empty queue (no earlier test's task)", timeout=60)
    first = sweep(*args, env=slurm | {"PYTHONPATH": str(services.ROOT)}, background=True)
    services.wait_for(lambda: _running_jobs(slurm), "a running SLURM task", timeout=180)
    first.send_signal(signal.SIGTERM)
    out, _ = first.communicate(timeout=120)
    assert first.returncode == 128 + signal.SIGTERM, out[-3000:]
    assert not _queued_jobs(slurm), "the launcher left tasks in the queue"
    _, (parent,), children = parents_and_children(server, "slurm-sigterm")
    assert parent.info.status == "FAILED" and parent.data.tags["cancelled"] == "SIGTERM"
    assert parent.data.metrics["n_lost"] == 8 and not children


def test_a_slurm_launcher_error_closes_the_parent_failed_in_one_line(server, slurm, tmp_path):
    done = sweep(
        tmp_path,
        server,
        "slurm-error",
        "seed=0,1",
        "hydra/launcher=slurm",
        "hydra.launcher.partition=gpu",
        env=slurm,
        expect=1,
    )
    assert "Traceback" not in done.stdout
    assert len([line for line in done.stdout.splitlines() if line.startswith("advirl: error:")]) == 1
    _, (parent,), children = parents_and_children(server, "slurm-error")
    assert parent.info.status == "FAILED" and "partition" in parent.data.tags["error"].lower() and not children
