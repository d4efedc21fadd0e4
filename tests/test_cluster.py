"""Sweeps on a real SLURM cluster and a real Ray cluster, into an MLflow server on PostgreSQL.

No mocks: tests/cluster/services.py starts each component on the loopback. Every sweep
is ``python -m advirl --multirun`` as a user types it, from a fresh launch directory.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from tests.cluster import services

pytestmark = pytest.mark.cluster

#: 40 CliffWorld points: 4 δ × 10 seeds.
GRID = ["delta=0,0.1,0.25,0.5", "seed=range(10)"]
#: 8 points for the fault tests: 2 δ × 4 seeds.
SMALL = ["delta=0,0.5", "seed=range(4)"]


@pytest.fixture(scope="module")
def server():
    with services.tracking_server() as uri:
        yield uri


@pytest.fixture(scope="module")
def slurm():
    with services.slurm_cluster() as env:
        yield env


@pytest.fixture(scope="module")
def ray_address():
    with services.ray_head() as address:
        yield address


def sweep(cwd: Path, uri: str, experiment: str, *overrides: str, env: dict[str, str] | None = None,
          background: bool = False) -> subprocess.CompletedProcess | subprocess.Popen:  # fmt: skip
    cmd = [sys.executable, "-m", "advirl", "--multirun", *overrides, f"tracking.uri={uri}",
           f"tracking.experiment={experiment}", "tracking.report=false", "hydra.job.chdir=false"]  # fmt: skip
    kwargs = dict(cwd=cwd, env=env or os.environ.copy(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if background:
        return subprocess.Popen(cmd, **kwargs)
    done = subprocess.run(cmd, timeout=600, **kwargs)
    assert done.returncode == 0, done.stdout[-3000:]
    return done


def parents_and_children(uri: str, experiment: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], max_results=5000)
    parents = sorted((r for r in runs if r.data.tags.get("advirl.sweep") == "true"), key=lambda r: r.info.start_time)
    children = [r for r in runs if r.data.tags.get("advirl.sweep") != "true"]
    return client, parents, children


def check_sweep(uri: str, experiment: str, points: int) -> None:
    """One FINISHED parent, its `points` FINISHED children, each a distinct point, config.yaml readable."""
    client, parents, children = parents_and_children(uri, experiment)
    errors = {r.data.tags["error"] for r in children if "error" in r.data.tags}
    assert len(parents) == 1 and parents[0].info.status == "FINISHED", f"points failed with: {sorted(errors)[:3]}"
    parent = parents[0]
    assert parent.data.metrics["n_finished"] == points and parent.data.metrics["n_jobs"] == points
    assert len(children) == points
    assert all(r.info.status == "FINISHED" for r in children)
    assert all(r.data.tags["mlflow.parentRunId"] == parent.info.run_id for r in children)
    assert len({r.data.tags["config_hash"] for r in children}) == points  # no duplicates
    run = children[0]
    path = client.download_artifacts(run.info.run_id, "config.yaml")  # through the server's proxy
    text = Path(path).read_text()
    assert f"delta: {run.data.params['delta']}" in text and f"seed: {run.data.params['seed']}" in text


def test_slurm_sweep_into_the_server(server, slurm, tmp_path):
    sweep(tmp_path, server, "slurm", *GRID, "hydra/launcher=slurm", "hydra.launcher.seeds_per_task=1", env=slurm)
    check_sweep(server, "slurm", 40)


def test_ray_sweep_into_the_server(server, ray_address, tmp_path):
    sweep(tmp_path, server, "ray", *GRID, "hydra/launcher=ray", f"hydra.launcher.ray.init.address={ray_address}",
          "hydra.launcher.seeds_per_task=1")  # fmt: skip
    check_sweep(server, "ray", 40)


def check_lost_then_resumed(uri: str, experiment: str, first: subprocess.Popen, again, points: int) -> None:
    """The first sweep ends FAILED with some points lost and the rest FINISHED, counted as
    the store has them; the same command then runs just the lost ones."""
    out, _ = first.communicate(timeout=600)
    assert first.returncode == 0, out[-3000:]
    _, parents, children = parents_and_children(uri, experiment)
    metrics = parents[0].data.metrics
    assert parents[0].info.status == "FAILED", out[-2000:]
    lost, finished = metrics["n_lost"], metrics["n_finished"]
    assert lost >= 1 and lost + finished == points and metrics["n_failed"] == 0
    assert Counter(r.info.status for r in children)["FINISHED"] == finished
    # A run the dying task was writing is closed FAILED and counted lost, never left RUNNING.
    assert all(r.data.tags["error"].startswith("lost:") for r in children if r.info.status != "FINISHED")

    again()
    _, parents, children = parents_and_children(uri, experiment)
    metrics = parents[1].data.metrics
    assert parents[1].info.status == "FINISHED"
    assert (metrics["n_skipped"], metrics["n_finished"], metrics["n_lost"]) == (finished, lost, 0)
    done = [r for r in children if r.info.status == "FINISHED"]
    assert len(done) == points and len({r.data.tags["config_hash"] for r in done}) == points


def test_a_cancelled_slurm_task_loses_its_points_and_a_rerun_runs_them(server, slurm, tmp_path):
    # Four tasks of two points, one at a time: cancel the first while it runs (its start-up
    # alone takes seconds, so it cannot have finished).
    args = (tmp_path, server, "slurm-fault", *SMALL, "hydra/launcher=slurm", "hydra.launcher.seeds_per_task=1",
            "hydra.launcher.array_parallelism=1")  # fmt: skip
    first = sweep(*args, env=slurm, background=True)

    def running() -> str | None:
        out = subprocess.run(["squeue", "-h", "-r", "-t", "R", "-o", "%i"], capture_output=True, text=True, env=slurm)
        return out.stdout.split()[0] if out.stdout.split() else None

    job = services.wait_for(running, "a running SLURM task", timeout=120, every=0.1)
    subprocess.run(["scancel", job], check=True, env=slurm)
    check_lost_then_resumed(server, "slurm-fault", first, lambda: sweep(*args, env=slurm), points=8)


def test_a_killed_ray_worker_loses_its_task_and_a_rerun_runs_it(server, ray_address, tmp_path):
    args = (tmp_path, server, "ray-fault", *SMALL, "hydra/launcher=ray", "hydra.launcher.seeds_per_task=1",
            f"hydra.launcher.ray.init.address={ray_address}", "hydra.launcher.ray.remote.num_cpus=2")  # fmt: skip
    first = sweep(*args, background=True)

    def worker() -> int | None:  # Ray titles a worker running a task after the task
        out = subprocess.run(["pgrep", "-f", "ray::run_task"], capture_output=True, text=True)
        return int(out.stdout.split()[0]) if out.stdout.split() else None

    os.kill(services.wait_for(worker, "a Ray worker running a task", timeout=120, every=0.05), signal.SIGKILL)
    check_lost_then_resumed(server, "ray-fault", first, lambda: sweep(*args), points=8)


def test_eight_writers_lose_and_duplicate_no_run(server, tmp_path):
    sys.path.insert(0, str(services.ROOT / "scripts"))
    from tracking_load import run_load

    on_server = run_load(server, writers=8, runs=400)
    assert on_server["written"] == on_server["stored"] == on_server["finished"] == 400, on_server
    assert (on_server["failed_writes"], on_server["lost"], on_server["duplicated"]) == (0, 0, 0), on_server
    assert on_server["artifact_readable"]
    # SQLite on one host: whatever it fails is reported, and nothing reported written is lost.
    on_sqlite = run_load(f"sqlite:///{tmp_path}/mlflow.db", writers=8, runs=400)
    assert on_sqlite["written"] + on_sqlite["failed_writes"] == 400, on_sqlite
    assert (on_sqlite["lost"], on_sqlite["duplicated"]) == (0, 0), on_sqlite
