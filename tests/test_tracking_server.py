"""The tracking server script's process and host handling, and the SLURM launcher's view of
the queue: what needs neither PostgreSQL nor SLURM (tests/test_cluster.py runs them for real)."""

import json
import os
import pwd
import re
import shutil
import socket
import subprocess
import sys
import tempfile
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


SCRIPT = [sys.executable, str(SCRIPTS / "tracking_server.py")]


def _stop(root: Path, **popen) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, "stop", "--root", str(root)], capture_output=True, text=True, timeout=60, **popen)


def test_stop_does_not_signal_a_process_that_is_not_the_server_it_started(tmp_path, bystander):
    root = tmp_path / "tracking"
    record = dict(pid=bystander.pid, started=start_ticks(bystander.pid) - 1, command=["sleep", "60"])
    _record(root, **record)  # the PID, reused
    done = _stop(root)
    assert done.returncode == 0, done.stderr
    assert f"names pid {bystander.pid}, which is not the server this script started" in done.stderr
    time.sleep(0.2)
    assert bystander.poll() is None  # still running: not signalled


def test_stop_signals_the_process_group_its_record_proves(tmp_path, bystander):
    root = tmp_path / "tracking"
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid), command=["sleep", "60"])
    server = tracking_server.Server(root, 5999, 5998)
    assert server.server_pid() == bystander.pid  # a group leader, its start time and command line as recorded
    assert _stop(root).returncode == 0
    assert bystander.wait(timeout=10) == -15  # SIGTERM


@pytest.mark.parametrize(
    "record, problem",
    [
        ({"pid": 0}, "its pid is not a process id above 1"),
        ({"pid": -1}, "its pid is not a process id above 1"),
        ({"pid": "12"}, "its pid is not a process id above 1"),
        ({"pid": 4242}, "it has no start time"),
        ({"pid": 4242, "started": 1}, "it has no command line"),
    ],
)
def test_a_malformed_record_is_an_error_naming_the_file_and_signals_nothing(tmp_path, record, problem):
    root = tmp_path / "tracking"
    _record(root, **record)
    # In a session of its own, as the shell that ran it: `pid 0` once signalled stop's own group.
    script = f"sleep 30 & {' '.join(SCRIPT)} stop --root {root}; echo after-stop $?; kill %1"
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60, start_new_session=True)
    assert "after-stop 1" in done.stdout, done.stdout + done.stderr
    assert f"{root / 'server.json'} is not a record this script wrote ({problem}" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_record_without_its_start_time_does_not_get_an_mlflow_server_look_alike_killed(tmp_path):
    root = tmp_path / "tracking"
    look_alike = subprocess.Popen(["bash", "-c", "sleep 60; :", "mlflow", "server"], start_new_session=True)
    try:
        _record(root, pid=look_alike.pid)
        assert _stop(root).returncode == 1
        (root / "server.json").write_text("{not json")
        done = _stop(root)
        assert done.returncode == 1 and "is not a record this script wrote" in done.stderr
        time.sleep(0.2)
        assert look_alike.poll() is None
    finally:
        look_alike.kill()
        look_alike.wait()


def test_a_recorded_pid_is_the_server_only_if_start_time_command_and_group_match(tmp_path, bystander):
    root = tmp_path / "tracking"
    server = tracking_server.Server(root, 5999, 5998)
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid), command=["sleep", "61"])
    assert server.server_pid() is None  # the right process, another command line
    _record(root, pid=bystander.pid, started=start_ticks(bystander.pid) + 1, command=["sleep", "60"])
    assert server.server_pid() is None  # another start time
    _record(root, pid=None)
    assert server.server_pid() is None
    in_our_group = subprocess.Popen(["sleep", "60"])  # not a group leader: its group is ours
    try:
        _record(root, pid=in_our_group.pid, started=start_ticks(in_our_group.pid), command=["sleep", "60"])
        assert server.server_pid() is None
    finally:
        in_our_group.kill()
        in_our_group.wait()


def _listen(port: int, user: str | None = None) -> subprocess.Popen:
    """A process listening on 127.0.0.1:``port`` (as ``user``, through runuser)."""
    code = (
        "import socket, sys, time; s = socket.socket(); s.bind(('127.0.0.1', int(sys.argv[1]))); s.listen(); "
        "print('up', flush=True); time.sleep(60)"
    )
    # Another user cannot run this venv's interpreter (it lives under /root): the system's, then.
    prefix, python = (["runuser", "-u", user, "--"], "/usr/bin/python3") if user else ([], sys.executable)
    proc = subprocess.Popen([*prefix, python, "-c", code, str(port)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    return proc


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="runs a listener as the user nobody (root's runuser)")


def test_the_listeners_of_a_port_are_found_with_their_user_and_pid():
    port = _free_port()
    assert tracking_server.listeners(port) == []
    ours = _listen(port)
    try:
        assert tracking_server.listeners(port) == [tracking_server.Listener(os.getuid(), ours.pid)]
    finally:
        ours.kill()
        ours.wait()


@needs_root
def test_start_refuses_a_port_another_user_listens_on_naming_them(tmp_path):
    port = _free_port()
    squatter = _listen(port, user="nobody")
    try:
        root = tmp_path / "tracking"
        started = subprocess.run(
            [*SCRIPT, "start", "--root", str(root), "--port", str(port), "--auth"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert started.returncode == 1, started.stdout + started.stderr
        holder = re.search(rf"port {port} is taken by pid (\d+) of user nobody", started.stderr)
        assert holder and Path(f"/proc/{holder.group(1)}").stat().st_uid == pwd.getpwnam("nobody").pw_uid
        assert not root.exists()  # refused before any work: no cluster, no credentials made
        server = tracking_server.Server(root, port, 5998)
        assert not server.answers_for_itself(squatter.pid + 10**6)
    finally:
        squatter.kill()
        squatter.wait()


@needs_root
def test_artifacts_and_secrets_are_made_private_to_their_owner():
    root = Path(tempfile.mkdtemp(prefix="advirl-private-"))  # a folder any user may enter (pytest's are 0700)
    root.chmod(0o755)
    server = tracking_server.Server(root, 5999, 5998)
    for folder in (server.artifacts / "3" / "run" / "artifacts", server.secrets):
        folder.mkdir(parents=True, mode=0o755)
    files = [server.artifacts / "3" / "run" / "artifacts" / "config.yaml", server.secrets / "auth.db"]
    for path in files:
        path.write_text("private")
        path.chmod(0o644)
    readable = ["runuser", "-u", "nobody", "--", "cat", str(files[0])]
    assert subprocess.run(readable, capture_output=True).returncode == 0  # readable by anyone, as before
    try:
        server._make_private()
        for path in files:
            assert path.stat().st_mode & 0o777 == 0o600
            assert subprocess.run(["runuser", "-u", "nobody", "--", "cat", str(path)], capture_output=True).returncode
        assert all(p.stat().st_mode & 0o777 == 0o700 for p in server.artifacts.rglob("*") if p.is_dir())
    finally:
        shutil.rmtree(root)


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
