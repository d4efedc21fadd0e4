"""The tracking server script's process and host handling, and the SLURM launcher's view of
the queue: what needs neither PostgreSQL nor SLURM (tests/test_cluster.py runs them for real)."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from advirl.processes import start_ticks

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))
import tracking_server  # noqa: E402


@pytest.fixture
def bystander():
    """An unrelated process, whose PID a stale server.json might name."""
    proc = subprocess.Popen(["sleep", "60"], start_new_session=True)
    yield proc
    proc.kill()
    proc.wait()


def _record(root: Path, **state) -> None:
    root.mkdir(parents=True, exist_ok=True)
    (root / "server.json").write_text(json.dumps({"port": 5999, "pg_port": 5998} | state))


def test_stop_does_not_signal_a_process_that_is_not_the_server_it_started(tmp_path, bystander):
    root = tmp_path / "tracking"
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid) - 1)  # the PID, reused
    done = subprocess.run(
        [sys.executable, str(SCRIPTS / "tracking_server.py"), "stop", "--root", str(root)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert f"names pid {bystander.pid}, which is not the server this script started" in done.stderr
    time.sleep(0.2)
    assert bystander.poll() is None  # still running: not signalled


def test_a_recorded_pid_is_the_server_only_if_start_time_and_command_match(tmp_path, bystander):
    root = tmp_path / "tracking"
    server = tracking_server.Server(root, 5999, 5998)
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid))
    assert server.server_pid() is None  # the right process, but not an mlflow server: `sleep`
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid) + 1)
    assert server.server_pid() is None
    _record(root, pid=None)
    assert server.server_pid() is None


def test_a_host_sets_the_printed_uri_and_the_allowed_hosts():
    local = tracking_server.Server(Path("/tmp/x"), 5999, 5998)
    assert local.uri == "http://127.0.0.1:5999" and "127.0.0.1:5999" in local.allowed_hosts()
    everywhere = tracking_server.Server(Path("/tmp/x"), 5999, 5998, host="0.0.0.0", allowed_hosts=("proxy.lab",))
    name = socket.getfqdn()
    assert everywhere.uri == f"http://{name}:5999"
    allowed = everywhere.allowed_hosts()
    assert {name, f"{name}:5999", socket.gethostname(), "proxy.lab", "localhost:5999"} <= set(allowed)
    one = tracking_server.Server(Path("/tmp/x"), 5999, 5998, host="10.1.2.3")
    assert one.uri == "http://10.1.2.3:5999" and "10.1.2.3:5999" in one.allowed_hosts()


def test_private_files_are_never_readable_by_others(tmp_path):
    path = tmp_path / "secret"
    path.write_text("old")
    path.chmod(0o644)
    tracking_server.write_private(path, "password")
    assert path.read_text() == "password" and path.stat().st_mode & 0o777 == 0o600


# --- the SLURM launcher's view of the queue (a fake squeue on PATH) ---


@pytest.fixture
def fake_squeue(tmp_path, monkeypatch):
    def install(stderr: str, code: int, stdout: str = "") -> None:
        tool = tmp_path / "bin" / "squeue"
        tool.parent.mkdir(exist_ok=True)
        tool.write_text(f"#!/bin/sh\nprintf '%s' '{stdout}'\nprintf '%s\\n' '{stderr}' >&2\nexit {code}\n")
        tool.chmod(0o755)

    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}:{os.environ['PATH']}")
    return install


def _slurm_engine():
    from advirl.clusters import SlurmEngine

    return SlurmEngine({}, set())  # _ended needs no submitit executor


def _job(tmp_path, job_id, with_result=False):
    result = tmp_path / f"{job_id}_result.pkl"
    if with_result:
        result.write_bytes(b"")
    return SimpleNamespace(job_id=job_id, paths=SimpleNamespace(result_pickle=result))


def test_jobs_of_an_array_the_controller_has_forgotten_have_ended(tmp_path, fake_squeue):
    # squeue names an array that aged out (MinJobAge) an invalid job id: its jobs have left the queue.
    fake_squeue("slurm_load_jobs error: Invalid job id specified", 1)
    jobs = [_job(tmp_path, "12_0"), _job(tmp_path, "12_1", with_result=True)]
    assert _slurm_engine()._ended(jobs) == ["12_0", "12_1"]


def test_while_squeue_fails_only_result_files_count_then_the_launcher_gives_up(tmp_path, fake_squeue, monkeypatch):
    from advirl import clusters

    fake_squeue("slurm_load_jobs error: Unable to contact slurm controller", 1)
    jobs = [_job(tmp_path, "12_0"), _job(tmp_path, "12_1", with_result=True)]
    launcher = _slurm_engine()
    assert launcher._ended(jobs) == ["12_1"]
    monkeypatch.setattr(clusters, "SQUEUE_GIVE_UP_S", 0)
    assert launcher._ended(jobs) == ["12_0", "12_1"]


def test_a_queued_job_has_not_ended(tmp_path, fake_squeue):
    fake_squeue("", 0, stdout="12_0")
    jobs = [_job(tmp_path, "12_0"), _job(tmp_path, "12_1")]
    assert _slurm_engine()._ended(jobs) == ["12_1"]
