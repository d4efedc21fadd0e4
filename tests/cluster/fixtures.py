"""What the `cluster` tests share: the MLflow server on PostgreSQL (a module-scoped fixture,
so each test module that uses it starts its own, and the modules run side by side under
pytest-xdist), and the sweep and its checks.

No mocks: tests/cluster/services.py starts each component on the loopback. Every sweep
is ``python -m advirl --multirun`` as a user types it, from a fresh launch directory.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from tests.background import summary
from tests.cluster import services
from tests.shared import shared

#: 8 CliffWorld points: 4 δ × 2 seeds, one task a seed.
GRID = ["delta=0,0.1,0.25,0.5", "seed=0,1"]
T = TypeVar("T")


@shared
def tracker():
    with services.tracking_server() as running:
        saved = {k: os.environ.get(k) for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")}
        os.environ.update({k: running.env[k] for k in saved})  # this process's client reads them too
        try:
            yield running
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@shared
def server(tracker):
    return tracker.uri


def sweep(
    cwd: Path,
    uri: str,
    experiment: str,
    *overrides: str,
    env: dict[str, str] | None = None,
    background: bool = False,
    expect: int = 0,
) -> subprocess.CompletedProcess | subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "advirl",
        "--multirun",
        *overrides,
        f"tracking.uri={uri}",
        f"tracking.experiment={experiment}",
        "tracking.report=false",
        "hydra.job.chdir=false",
    ]
    kwargs = dict(cwd=cwd, env=env or os.environ.copy(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if background:
        return subprocess.Popen(cmd, **kwargs)
    done = subprocess.run(cmd, timeout=600, **kwargs)
    assert done.returncode == expect, done.stdout[-3000:]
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


def check_lost_then_resumed(
    uri: str, experiment: str, first: subprocess.Popen, again: Callable[[], T], points: int, cause: str
) -> T:
    """The first sweep ends FAILED (exit 4) with some points lost and the rest FINISHED, the
    same counts in its summary, the parent and the store; the same command then runs just
    the lost ones, in the tasks that had them. Returns what ``again`` (the re-run) returned."""
    out, _ = first.communicate(timeout=600)
    assert first.returncode == 4, out[-3000:]
    _, parents, children = parents_and_children(uri, experiment)
    metrics = parents[0].data.metrics
    assert parents[0].info.status == "FAILED", out[-2000:]
    lost, finished = metrics["n_lost"], metrics["n_finished"]
    assert lost >= 1 and lost + finished == points and metrics["n_failed"] == 0
    assert summary(out) == {"finished": finished, "failed": 0, "skipped": 0, "lost": lost}
    assert Counter(r.info.status for r in children)["FINISHED"] == finished
    # A run the dying task was writing is closed FAILED and counted lost, never left RUNNING.
    assert all(r.data.tags["error"].startswith("lost:") for r in children if r.info.status != "FINISHED")
    assert cause in out, out[-3000:]

    rerun = again()
    _, parents, children = parents_and_children(uri, experiment)
    metrics = parents[1].data.metrics
    assert parents[1].info.status == "FINISHED"
    assert (metrics["n_skipped"], metrics["n_finished"], metrics["n_lost"]) == (finished, lost, 0)
    done = [r for r in children if r.info.status == "FINISHED"]
    assert len(done) == points and len({r.data.tags["config_hash"] for r in done}) == points
    return rerun
