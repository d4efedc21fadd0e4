"""Sweeps on a real SLURM cluster and a real Ray cluster, into an MLflow server on PostgreSQL.

No mocks: tests/cluster/services.py starts each component on the loopback. Every sweep
is ``python -m advirl --multirun`` as a user types it, from a fresh launch directory.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections import Counter
from pathlib import Path

import pytest

from tests.background import SAYS_DOWN, Sweep, summary
from tests.cluster import services

pytestmark = pytest.mark.cluster

#: 16 CliffWorld points: 4 δ × 4 seeds, one task a seed.
GRID = ["delta=0,0.1,0.25,0.5", "seed=range(4)"]
#: 8 points for the fault tests: 2 δ × 4 seeds.
SMALL = ["delta=0,0.5", "seed=range(4)"]


@pytest.fixture(scope="module")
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


@pytest.fixture(scope="module")
def server(tracker):
    return tracker.uri


@pytest.fixture(scope="module")
def slurm(tracker):
    with services.slurm_cluster() as env:
        yield env | {k: tracker.env[k] for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")}


@pytest.fixture(scope="module")
def ray_cluster(tracker):
    with services.ray_head() as (address, env):
        yield address, env | {k: tracker.env[k] for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")}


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


def test_slurm_sweep_into_the_server(server, slurm, tmp_path):
    sweep(tmp_path, server, "slurm", *GRID, "hydra/launcher=slurm", "hydra.launcher.seeds_per_task=1", env=slurm)
    check_sweep(server, "slurm", 16)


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
    check_sweep(server, "ray", 16)
    assert "listen on every interface of their nodes" in done.stdout and "token authentication is on" in done.stdout


def check_lost_then_resumed(uri: str, experiment: str, first: subprocess.Popen, again, points: int, cause: str) -> None:
    """The first sweep ends FAILED (exit 4) with some points lost and the rest FINISHED, the
    same counts in its summary, the parent and the store; the same command then runs just
    the lost ones, in the tasks that had them."""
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


def test_a_killed_ray_worker_loses_its_task_and_a_rerun_runs_it(server, ray_cluster, tmp_path):
    address, env = ray_cluster
    args = (
        tmp_path,
        server,
        "ray-fault",
        *SMALL,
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
        server, "ray-fault", first, lambda: sweep(*args, env=env), points=8, cause="lost: its task died"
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


def test_the_stores_ask_for_their_passwords(tracker):
    assert f"removing {tracker.root / 'pgdata'}, left empty by a start that failed" in tracker.started
    assert (tracker.root / "secrets").stat().st_mode & 0o777 == 0o700
    for secret in ("pgpass", "credentials", "auth.ini", "flask_secret"):
        assert (tracker.root / "secrets" / secret).stat().st_mode & 0o777 == 0o600
    # PostgreSQL over TCP: refused without the password, to a local user without the file too.
    psql = [
        "psql",
        "-h",
        "127.0.0.1",
        "-p",
        str(tracker.pg_port),
        "-U",
        "advirl",
        "-d",
        "mlflow",
        "-w",
        "-tAc",
        "SELECT 1",
    ]
    bare = {k: v for k, v in os.environ.items() if not k.startswith("PG")}
    refused = subprocess.run(psql, capture_output=True, text=True, env=bare)
    assert refused.returncode != 0 and "password" in refused.stderr
    other_user = subprocess.run(["runuser", "-u", "nobody", "--", *psql], capture_output=True, text=True, env=bare)
    assert other_user.returncode != 0 and "password" in other_user.stderr
    allowed = subprocess.run(
        psql, capture_output=True, text=True, env=bare | {"PGPASSFILE": str(tracker.root / "secrets" / "pgpass")}
    )
    assert allowed.returncode == 0 and allowed.stdout.strip() == "1", allowed.stderr
    # MLflow's API: 401 without the credentials, 200 with them.
    url = f"{tracker.uri}/api/2.0/mlflow/experiments/search?max_results=1"
    with pytest.raises(urllib.error.HTTPError) as denied:
        urllib.request.urlopen(url, timeout=10)
    assert denied.value.code == 401
    request = urllib.request.Request(url)
    user, password = tracker.env["MLFLOW_TRACKING_USERNAME"], tracker.env["MLFLOW_TRACKING_PASSWORD"]
    request.add_unredirected_header(
        "Authorization", "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()
    )
    assert urllib.request.urlopen(request, timeout=10).status == 200


def test_the_servers_artifacts_and_user_store_are_private_to_its_owner(tracker, tmp_path):
    # After a sweep through the server, every artifact it stored and MLflow's user store are
    # the owner's alone, even where every folder above them lets other users in.
    sweep(tmp_path, tracker.uri, "private", "seed=0", "delta=0", env=tracker.env)
    files = [p for p in (tracker.root / "artifacts").rglob("*") if p.is_file()]
    assert any(p.name == "config.yaml" for p in files)
    for path in [*files, tracker.root / "secrets" / "auth.db"]:
        assert path.stat().st_mode & 0o777 == 0o600, path
    folders = [tracker.root / "artifacts", *(p for p in (tracker.root / "artifacts").rglob("*") if p.is_dir())]
    assert all(p.stat().st_mode & 0o777 == 0o700 for p in folders)
    config = next(p for p in files if p.name == "config.yaml")
    read = subprocess.run(["runuser", "-u", "nobody", "--", "head", str(config)], capture_output=True, text=True)
    assert read.returncode != 0 and "Permission denied" in read.stderr


def test_the_server_is_the_listener_status_and_stop_prove(tracker):
    # The recorded process leads its own group, with its start time and command line, and owns the port.
    server = tracking_server_module().Server(tracker.root, urllib.parse.urlparse(tracker.uri).port, tracker.pg_port)
    pid = server.server_pid()
    assert pid is not None and server.answers_for_itself(pid)
    assert tracker.script("status").returncode == 0


def tracking_server_module():
    sys.path.insert(0, str(services.ROOT / "scripts"))
    import tracking_server

    return tracking_server


def test_eight_writers_lose_and_duplicate_no_run(server, tmp_path):
    sys.path.insert(0, str(services.ROOT / "scripts"))
    from tracking_load import run_load

    on_server = run_load(server, writers=8, runs=200)  # docs/bench/load_*.json: 400, by scripts/tracking_load.py
    assert on_server["written"] == on_server["stored"] == on_server["finished"] == 200, on_server
    assert (on_server["failed_writes"], on_server["lost"], on_server["duplicated"]) == (0, 0, 0), on_server
    assert on_server["artifact_readable"]
    # SQLite on one host: whatever it fails is reported, and nothing reported written is lost.
    on_sqlite = run_load(f"sqlite:///{tmp_path}/mlflow.db", writers=8, runs=200)
    assert on_sqlite["written"] + on_sqlite["failed_writes"] == 200, on_sqlite
    assert (on_sqlite["lost"], on_sqlite["duplicated"]) == (0, 0), on_sqlite


def test_a_first_start_postgres_cannot_reach_fails_at_once_and_leaves_nothing_half_made(tracker, tmp_path):
    # pytest's tmp_path is 0700 and root's: the postgres user cannot enter it.
    root = tmp_path / "tracking"
    started = subprocess.run(
        [*services.SERVER_SCRIPT, "start", "--root", str(root)], capture_output=True, text=True, timeout=60
    )
    assert started.returncode != 0 and "the postgres user cannot enter" in started.stderr, started.stderr
    assert "chmod o+x" in started.stderr and "Traceback" not in started.stderr
    assert not (root / "pgdata").exists() and not (root / "pgdata.partial").exists()


def test_the_server_answers_other_hosts_by_the_name_it_prints(tracker):
    # Last: it restarts the module's server on every interface.
    assert tracker.script("stop").returncode == 0
    started = tracker.script("start", "--host", "0.0.0.0")
    assert started.returncode == 0, started.stderr
    uri = started.stdout.strip().splitlines()[-1].removeprefix("tracking.uri=")
    assert uri == f"http://{socket.getfqdn()}:{urllib.parse.urlparse(tracker.uri).port}"
    port = urllib.parse.urlparse(uri).port
    request = urllib.request.Request(f"http://127.0.0.1:{port}/health", headers={"Host": f"{socket.getfqdn()}:{port}"})
    assert urllib.request.urlopen(request, timeout=10).status == 200  # MLflow's host check lets it through
    sweep(Path(tempfile.mkdtemp()), uri, "by-name", "seed=0", "delta=0", env=tracker.env)
    check_sweep(uri, "by-name", 1)
