"""A sweep whose tracking server goes away mid-way, on the local launcher, into a real
``mlflow server`` (SQLite behind it) killed with SIGKILL and started again on its port.

Within seconds the sweep says in one line that the store does not answer. Its points retry
their writes for ``tracking.outage`` seconds. After a short outage the sweep completes as
if nothing had happened. After a long one, it exits 4 with the unwritten points lost, and a
re-run runs just those and writes the dead sweep's counts to its parent. The SLURM variant
is in tests/test_cluster_slurm.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.background import SAYS_DOWN, Sweep, summary
from tests.cluster.services import free_port, mlflow_server_env, wait_for

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
#: 8 points, 2 δ × 4 seeds, one task a seed; the builder holds seeds 2 and 3 at a gate.
GRID = ["delta=0,0.5", "seed=range(4)", "n_demos=30", "evaluator.n_eval=10", "figures=false"]
HELD = [f"hydra.searchpath=[file://{REPO / 'tests' / 'conf'}]", "env=mortal", "trusted_packages=[tests]"]


class Server:
    """``mlflow server`` on a SQLite file, in its own process group, on one port for its life."""

    def __init__(self, root: Path):
        self.root, self.port = root, free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def answers(self) -> bool:
        try:
            urllib.request.urlopen(f"{self.uri}/health", timeout=1).close()
        except OSError:
            return False
        return True

    def start(self) -> None:
        command = [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(self.port)]
        command += ["--backend-store-uri", f"sqlite:///{self.root / 'mlflow.db'}", "--workers", "1"]
        command += ["--artifacts-destination", (self.root / "artifacts").as_uri()]
        with open(self.root / "server.log", "ab") as log:
            self.proc = subprocess.Popen(
                command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=mlflow_server_env()
            )
        wait_for(self.answers, "mlflow server to answer", timeout=120)

    def kill(self) -> None:
        assert self.proc is not None
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        wait_for(lambda: not self.answers(), "the killed server to stop answering", timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)

    def runs(self, experiment: str) -> tuple[list, list]:
        """The experiment's sweep parents (oldest first) and its points' runs."""
        from mlflow.tracking import MlflowClient

        client = MlflowClient(self.uri)
        found = client.get_experiment_by_name(experiment)
        runs = client.search_runs([found.experiment_id], max_results=1000) if found else []
        parents = [r for r in runs if r.data.tags.get("advirl.sweep") == "true"]
        points = [r for r in runs if r.data.tags.get("advirl.sweep") != "true"]
        return sorted(parents, key=lambda r: r.info.start_time), points


def _held_sweep(tmp_path: Path, server: Server, experiment: str, outage: float) -> tuple[Sweep, Path, float]:
    """A sweep whose seeds 0 and 1 are written, its seeds 2 and 3 held at a gate, then the
    server killed: the sweep, its gate, and when the server died."""
    gate = tmp_path / f"gate-{experiment}"
    overrides = [*GRID, *HELD, f"env.gate={gate}", "env.gate_at=[2,3]", f"tracking.outage={outage}"]
    overrides += [f"tracking.uri={server.uri}", f"tracking.experiment={experiment}", "tracking.report=false"]
    sweep = Sweep(tmp_path, *overrides, "hydra.launcher.n_jobs=2", "hydra.launcher.seeds_per_task=1")

    def written() -> bool:
        return sum(r.info.status == "FINISHED" for r in server.runs(experiment)[1]) >= 4

    wait_for(written, "seeds 0 and 1 written", timeout=180)
    server.kill()
    return sweep, gate, time.monotonic()


def test_a_sweep_rides_out_a_short_outage(tmp_path):
    # The held points compute while the server is down, their writes retry, and the server
    # is back long before tracking.outage runs out.
    server = Server(tmp_path)
    server.start()
    try:
        sweep, gate, killed = _held_sweep(tmp_path, server, "short", outage=120)
        assert sweep.said(SAYS_DOWN, timeout=30) - killed < 10  # within seconds, not at the scheduler's limit
        gate.touch()
        time.sleep(4)  # the points are done and retrying
        server.start()
        sweep.said("answers again", timeout=60)
        code, out = sweep.end(timeout=180)
        assert code == 0, out[-3000:]
        parents, children = server.runs("short")
        assert [p.info.status for p in parents] == ["FINISHED"]
        assert parents[0].data.metrics["n_finished"] == 8 and parents[0].data.metrics["n_lost"] == 0
        assert len(children) == 8 and {r.info.status for r in children} == {"FINISHED"}
        assert len({r.data.tags["config_hash"] for r in children}) == 8  # no point written twice
    finally:
        server.stop()


def test_after_a_long_outage_the_sweep_loses_its_held_points_and_a_rerun_runs_just_those(tmp_path):
    # After tracking.outage seconds the held points are lost, every task is collected, and
    # the launcher exits 4 long before the server comes back.
    server = Server(tmp_path)
    server.start()
    try:
        sweep, gate, killed = _held_sweep(tmp_path, server, "long", outage=4)
        assert sweep.said(SAYS_DOWN, timeout=30) - killed < 10
        gate.touch()
        code, out = sweep.end(timeout=120)
        assert code == 4, out[-3000:]
        assert summary(out) == {"finished": 4, "failed": 0, "skipped": 0, "lost": 4}, out[-2000:]
        assert "could not be closed with its counts" in out and "the next sweep into experiment 'long'" in out
        server.start()
        parents, children = server.runs("long")
        assert [p.info.status for p in parents] == ["RUNNING"] and len(children) == 4

        # The re-run runs just the 4 lost points, and closes the dead sweep's parent with its counts.
        rerun = [*GRID, *HELD, f"env.gate={gate}", "env.gate_at=[2,3]", f"tracking.uri={server.uri}"]
        rerun += ["tracking.experiment=long"]  # tracking.outage is not part of a point
        again = Sweep(tmp_path, *rerun, "tracking.report=false", "hydra.launcher.n_jobs=2")
        code, out = again.end(timeout=180)
        assert code == 0, out[-3000:]
        assert "8 points (4 already FINISHED)" in out, out[-2000:]
        (first, second), children = server.runs("long")
        assert first.info.status == "FAILED" and second.info.status == "FINISHED"
        counts = {k: first.data.metrics[f"n_{k}"] for k in ("finished", "lost", "jobs")}
        assert counts == {"finished": 4, "lost": 4, "jobs": 8}
        assert (second.data.metrics["n_skipped"], second.data.metrics["n_finished"]) == (4, 4)
        assert len(children) == 8 and len({r.data.tags["config_hash"] for r in children}) == 8
    finally:
        server.stop()
