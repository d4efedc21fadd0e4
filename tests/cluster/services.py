"""Real components for the `cluster` tests, each started on the loopback and stopped after.

* the MLflow tracking server on PostgreSQL with MLflow's authentication, through
  ``scripts/tracking_server.py start --auth`` (what a user runs);
* a single-node SLURM cluster: munged, slurmctld and slurmd from ``slurm.conf`` here;
* a Ray head node with 2 CPUs and token authentication.

Each is a context manager. Where a component is not installed the test is skipped, or,
with ``ADVIRL_REQUIRE_CLUSTER=1`` (``.ci/run``), fails.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import types
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def require(*commands: str, modules: tuple[str, ...] = ()) -> None:
    """Skip (or, in CI, fail) unless every command is on PATH and every module imports."""
    missing = [c for c in commands if shutil.which(c) is None and not Path(c).exists()]
    for module in modules:
        try:
            __import__(module)
        except ImportError:
            missing.append(f"python module {module}")
    if missing:
        message = f"not installed: {', '.join(missing)} (.ci/run installs them)"
        if os.environ.get("ADVIRL_REQUIRE_CLUSTER") == "1":
            pytest.fail(message)
        pytest.skip(message)


def script(name: str) -> types.ModuleType:
    """The module of ``scripts/<name>.py``."""
    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    return importlib.import_module(name)


def mlflow_server_env() -> dict[str, str]:
    """The environment scripts/tracking_server.py starts ``mlflow server`` in (its job runner off),
    for the tests that start one of their own."""
    return script("tracking_server").server_env(dict(os.environ))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(check, what: str, timeout: float = 60.0, every: float = 0.2):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = check()
        if result:
            return result
        time.sleep(every)
    raise TimeoutError(f"{what}: not after {timeout:.0f} s")


def world_readable_dir(prefix: str) -> Path:
    """A fresh directory that PostgreSQL's own user can enter (pytest's are root-only)."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    path.chmod(0o755)
    return path


@dataclasses.dataclass(frozen=True)
class TrackingServer:
    """A running ``scripts/tracking_server.py --auth`` server: its URI, data directory and
    PostgreSQL port, its first start's output, and the environment that holds its credentials."""

    uri: str
    root: Path
    pg_port: int
    started: str
    env: dict[str, str]

    def script(self, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*SERVER_SCRIPT, *args, "--root", str(self.root)], capture_output=True, text=True, timeout=timeout
        )


SERVER_SCRIPT = [sys.executable, str(ROOT / "scripts" / "tracking_server.py")]


@contextlib.contextmanager
def tracking_server() -> Iterator[TrackingServer]:
    """``scripts/tracking_server.py start --auth`` in a directory where an earlier start
    failed (an empty ``pgdata`` left behind, as older versions of the script did)."""
    require("psql", "runuser", modules=("psycopg2", "flask_wtf"))
    root = world_readable_dir("advirl-tracking-")
    (root / "pgdata").mkdir()
    pg_port = free_port()
    ports = ["--root", str(root), "--port", str(free_port()), "--pg-port", str(pg_port)]
    try:
        started = subprocess.run(
            [*SERVER_SCRIPT, "start", "--auth", *ports], capture_output=True, text=True, timeout=300
        )
        assert started.returncode == 0, started.stdout + started.stderr
        uri = started.stdout.strip().splitlines()[-1].removeprefix("tracking.uri=")
        credentials = dict(line.split("=", 1) for line in (root / "secrets" / "credentials").read_text().split())
        yield TrackingServer(uri, root, pg_port, started.stderr, os.environ | credentials)
    finally:
        subprocess.run([*SERVER_SCRIPT, "stop", "--root", str(root)], capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)


@contextlib.contextmanager
def slurm_cluster() -> Iterator[dict[str, str]]:
    """munged, slurmctld and slurmd (one node, 2 CPUs); yields the environment to submit with."""
    require("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "runuser")
    state = world_readable_dir("advirl-slurm-")
    munge = state / "munge"
    munge.mkdir()
    shutil.chown(munge, "munge", "munge")
    socket_path = munge / "munge.socket"
    conf = state / "slurm.conf"
    conf.write_text(
        (ROOT / "tests" / "cluster" / "slurm.conf")
        .read_text()
        .format(ctld_port=free_port(), d_port=free_port(), state=state, munge_socket=socket_path)
    )
    for sub in ("ctld", "d"):
        (state / sub).mkdir()
    env = os.environ | {"SLURM_CONF": str(conf)}

    def start(cmd: list[str]) -> None:
        result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=30)
        assert result.returncode == 0, f"{cmd[0]} did not start: {result.stdout}{result.stderr}"

    try:
        start(
            [
                "runuser",
                "-u",
                "munge",
                "--",
                "munged",
                f"--socket={socket_path}",
                f"--pid-file={munge / 'munged.pid'}",
                f"--log-file={munge / 'munged.log'}",
                f"--seed-file={munge / 'seed'}",
            ]
        )
        start(["slurmctld", "-f", str(conf)])
        start(["slurmd", "-f", str(conf), "-N", "localhost"])

        def idle() -> bool:
            out = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True, env=env)
            return out.stdout.strip() == "idle"

        wait_for(idle, "the SLURM node to be idle", timeout=30)
        yield env
    finally:
        subprocess.run(["scancel", "--user", "root"], capture_output=True, env=env)
        for pid_file in (state / "slurmd.pid", state / "slurmctld.pid", munge / "munged.pid"):
            with contextlib.suppress(OSError, ValueError):
                os.kill(int(pid_file.read_text()), signal.SIGTERM)
        time.sleep(1)
        shutil.rmtree(state, ignore_errors=True)


@contextlib.contextmanager
def ray_head() -> Iterator[tuple[str, dict[str, str]]]:
    """``ray start --head`` with 2 CPUs and token authentication; yields its address and the
    environment a driver needs to connect (the token)."""
    require(str(BIN / "ray"), modules=("ray",))
    port = free_port()
    temp = tempfile.mkdtemp(prefix="advirl-ray-")
    token = Path(temp) / "auth_token"
    token.write_text(uuid.uuid4().hex + uuid.uuid4().hex)
    token.chmod(0o600)
    env = os.environ | {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)}
    # Ray runs its workers at nice 15, so on a machine the rest of the suite keeps busy a
    # task waited minutes for a core (a killed worker's test: 18 s alone, 250 s beside it).
    env["RAY_worker_niceness"] = "0"
    cmd = [
        str(BIN / "ray"),
        "start",
        "--head",
        "--num-cpus",
        "2",
        "--node-ip-address",
        "127.0.0.1",
        "--port",
        str(port),
        "--include-dashboard=false",
        "--disable-usage-stats",
        "--temp-dir",
        temp,
    ]
    try:
        started = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
        assert started.returncode == 0, started.stdout + started.stderr
        yield f"127.0.0.1:{port}", env
    finally:
        subprocess.run([str(BIN / "ray"), "stop", "--force"], capture_output=True, timeout=60, env=env)
        shutil.rmtree(temp, ignore_errors=True)
