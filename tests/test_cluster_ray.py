"""Sweeps on a real Ray head node (token authentication) into the MLflow server: a sweep,
a killed worker, and a driver without the token.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from tests.cluster import services
from tests.cluster.fixtures import GRID, check_lost_then_resumed, check_sweep, sweep
from tests.shared import shared

pytestmark = pytest.mark.cluster


@shared
def ray_cluster(tracker):
    with services.ray_head() as (address, env):
        yield address, env | {k: tracker.env[k] for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")}


def test_ray_sweep_into_the_server(server, ray_cluster, tmp_path):
    address, env = ray_cluster
    done = sweep(
        tmp_path,
        server,
        "ray",
        *GRID,
        "hydra/launcher=ray",
        f"hydra.launcher.ray.init.address={address}",
        "hydra.launcher.seeds_per_task=1",
        env=env,
    )
    check_sweep(server, "ray", 8)
    assert "listen on every interface of their nodes" in done.stdout and "token authentication is on" in done.stdout


def test_a_killed_ray_worker_loses_its_task_and_a_rerun_runs_it(server, ray_cluster, tmp_path):
    address, env = ray_cluster
    args = (
        tmp_path,
        server,
        "ray-fault",
        "delta=0,0.5",
        "seed=0,1",  # two tasks: one killed, and the re-run finds the other's points FINISHED
        "hydra/launcher=ray",
        "hydra.launcher.seeds_per_task=1",
        f"hydra.launcher.ray.init.address={address}",
        "hydra.launcher.ray.remote.num_cpus=2",
    )
    first = sweep(*args, background=True, env=env)

    def worker() -> int | None:  # Ray titles a worker running a task after the task
        out = subprocess.run(["pgrep", "-f", "ray::run_task"], capture_output=True, text=True)
        return int(out.stdout.split()[0]) if out.stdout.split() else None

    os.kill(services.wait_for(worker, "a Ray worker running a task", timeout=120, every=0.05), signal.SIGKILL)
    check_lost_then_resumed(
        server, "ray-fault", first, lambda: sweep(*args, env=env), points=4, cause="lost: its task died"
    )


def test_a_ray_driver_without_the_token_is_refused(ray_cluster):
    address, env = ray_cluster
    bare = {k: v for k, v in env.items() if not k.startswith("RAY_AUTH")}
    script = f"import ray; ray.init(address={address!r}); print('connected', flush=True)"
    driver = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=bare
    )
    # Ray ≤ 2.60: the GCS refuses each try (InvalidAuthToken), the driver retrying for ~20 s;
    # Ray 2.61 learns from the GCS that the cluster wants a token and raises at once.
    try:
        for line in driver.stdout:
            assert "connected" not in line
            if "InvalidAuthToken" in line or "AuthenticationError: Token authentication" in line:
                break
        else:
            pytest.fail("the driver ended without being refused for its token")
    finally:
        driver.kill()
        driver.wait()
