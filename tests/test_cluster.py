"""The MLflow tracking server on PostgreSQL, for real: its passwords, its private files,
its start and stop, eight writers at once, and the name it answers other hosts by. The
sweeps on SLURM and Ray are in tests/test_cluster_slurm.py and tests/test_cluster_ray.py
(each with its own server, so that the three modules run side by side).
"""

from __future__ import annotations

import base64
import os
import socket
import subprocess
import urllib.error
import urllib.parse
import urllib.request

import pytest

from tests.cluster import services
from tests.cluster.fixtures import sweep

pytestmark = pytest.mark.cluster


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
    port = urllib.parse.urlparse(tracker.uri).port
    server = services.script("tracking_server").Server(tracker.root, port, tracker.pg_port)
    pid = server.server_pid()
    assert pid is not None and server.answers_for_itself(pid)
    assert tracker.script("status").returncode == 0


def test_eight_writers_lose_and_duplicate_no_run(server, tmp_path):
    run_load = services.script("tracking_load").run_load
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
    from mlflow.tracking import MlflowClient  # a client addressing it by that name writes and reads a run

    client = MlflowClient(uri)
    run = client.create_run(client.create_experiment("by-name"))
    client.log_metric(run.info.run_id, "return_deployed", 1.5)
    assert client.get_run(run.info.run_id).data.metrics == {"return_deployed": 1.5}
