"""An MLflow tracking server on PostgreSQL, for sweeps with many writers or many hosts.

    python scripts/tracking_server.py start [--root .tracking] [--port 5000] [--pg-port 5433] [--host 127.0.0.1]
    python scripts/tracking_server.py status
    python scripts/tracking_server.py stop

``start`` initialises a PostgreSQL cluster in ``ROOT/pgdata`` (Debian's ``postgresql``
package; bound to 127.0.0.1, trust authentication for local users), creates the
``mlflow`` database, runs ``mlflow db upgrade`` on it, and starts ``mlflow server`` with
that backend store and proxied artifacts in ``ROOT/artifacts``: workers send their
artifacts through the server and need no shared storage. It then prints the
``tracking.uri`` to pass to ``python -m advirl``. It is idempotent: a running server is
left alone. PostgreSQL refuses to run as root, so under root its commands run as the
``postgres`` user, who then owns ``ROOT/pgdata`` (ROOT's parents must be readable to it).

The server listens on 127.0.0.1 unless ``--host`` says otherwise: for workers on other
hosts, ``--host 0.0.0.0`` on a trusted network, or a reverse proxy with authentication
(the server has none). PostgreSQL always stays on the loopback.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

DATABASE = "mlflow"
USER = "advirl"


def pg_bin(name: str) -> str:
    """A PostgreSQL server binary: on PATH, or in Debian's versioned directory."""
    found = shutil.which(name)
    if found:
        return found
    versions = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: int(p.parent.name))
    if not versions:
        sys.exit(f"tracking-server: {name} not found: install PostgreSQL (apt-get install postgresql)")
    return str(versions[-1] / name)


def as_pg_user(cmd: list[str]) -> list[str]:
    return ["runuser", "-u", "postgres", "--", *cmd] if os.geteuid() == 0 else cmd


def run(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if result.returncode != 0:
        sys.exit(f"tracking-server: {' '.join(cmd)} failed:\n{result.stdout}{result.stderr}")
    return result


class Server:
    def __init__(self, root: Path, port: int, pg_port: int, host: str = "127.0.0.1"):
        self.root = root.resolve()
        self.pgdata, self.artifacts = self.root / "pgdata", self.root / "artifacts"
        self.state = self.root / "server.json"
        self.port, self.pg_port, self.host = port, pg_port, host

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def backend(self) -> str:
        # psycopg2 by name: SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3.
        return f"postgresql+psycopg2://{USER}@127.0.0.1:{self.pg_port}/{DATABASE}"

    def postgres_running(self) -> bool:
        status = subprocess.run(as_pg_user([pg_bin("pg_ctl"), "status", "-D", str(self.pgdata)]), capture_output=True)
        return status.returncode == 0

    def server_pid(self) -> int | None:
        if not self.state.is_file():
            return None
        pid = json.loads(self.state.read_text())["pid"]
        if pid is None:
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        return pid

    def healthy(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as response:
                return response.status == 200
        except OSError:
            return False

    def start(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        self.artifacts.mkdir(exist_ok=True)
        if not self.pgdata.is_dir():
            self.pgdata.mkdir()
            if os.geteuid() == 0:
                shutil.chown(self.pgdata, "postgres", "postgres")
            run(as_pg_user([pg_bin("initdb"), "-D", str(self.pgdata), "-U", USER, "--auth=trust", "-E", "UTF8"]))
        if not self.postgres_running():
            options = f"-c listen_addresses=127.0.0.1 -p {self.pg_port} -k {self.pgdata}"
            log = self.pgdata / "postgres.log"
            run(as_pg_user([pg_bin("pg_ctl"), "start", "-w", "-D", str(self.pgdata), "-l", str(log), "-o", options]))
        exists = run([pg_bin("psql"), "-h", "127.0.0.1", "-p", str(self.pg_port), "-U", USER, "-d", "postgres",
                      "-tAc", f"SELECT 1 FROM pg_database WHERE datname = '{DATABASE}'"])  # fmt: skip
        if exists.stdout.strip() != "1":
            run([pg_bin("createdb"), "-h", "127.0.0.1", "-p", str(self.pg_port), "-U", USER, DATABASE])
        mlflow = str(Path(sys.executable).with_name("mlflow"))
        if self.server_pid() is None:
            run([mlflow, "db", "upgrade", self.backend])
            log = open(self.root / "mlflow-server.log", "ab")  # noqa: SIM115 (the server's, for its life)
            server = subprocess.Popen(
                [mlflow, "server", "--backend-store-uri", self.backend,
                 "--artifacts-destination", self.artifacts.as_uri(), "--host", self.host, "--port", str(self.port)],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
            self.state.write_text(json.dumps({"pid": server.pid, "port": self.port, "pg_port": self.pg_port}))
            deadline = time.monotonic() + 60
            while not self.healthy():
                if server.poll() is not None or time.monotonic() > deadline:
                    sys.exit(f"tracking-server: mlflow server did not start; see {self.root / 'mlflow-server.log'}")
                time.sleep(0.3)
        print(f"tracking.uri={self.uri}")

    def stop(self) -> None:
        pid = self.server_pid()
        if pid is not None:
            os.killpg(pid, signal.SIGTERM)  # the server and its workers
            deadline = time.monotonic() + 20
            while self.server_pid() is not None and time.monotonic() < deadline:
                time.sleep(0.2)
        if not self.root.is_dir():
            print("tracking server: nothing here to stop")
            return
        # The ports stay, so that status and the next start use the same ones.
        self.state.write_text(json.dumps({"pid": None, "port": self.port, "pg_port": self.pg_port}))
        if self.pgdata.is_dir() and self.postgres_running():
            run(as_pg_user([pg_bin("pg_ctl"), "stop", "-w", "-m", "fast", "-D", str(self.pgdata)]))
        print("tracking server stopped")

    def status(self) -> int:
        postgres = self.pgdata.is_dir() and self.postgres_running()
        server = self.server_pid() is not None and self.healthy()
        print(f"postgres: {'running' if postgres else 'stopped'} (127.0.0.1:{self.pg_port}, {self.pgdata})")
        print(f"mlflow server: {'running' if server else 'stopped'} ({self.uri})")
        if server:
            print(f"tracking.uri={self.uri}")
        return 0 if postgres and server else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=("start", "stop", "status"))
    parser.add_argument("--root", type=Path, default=Path(".tracking"), help="data directory (default .tracking)")
    parser.add_argument("--port", type=int, default=None, help="mlflow server port (default 5000)")
    parser.add_argument("--pg-port", type=int, default=None, help="PostgreSQL port (default 5433)")
    parser.add_argument("--host", default="127.0.0.1", help="the server's interface (default 127.0.0.1)")
    args = parser.parse_args(argv)
    saved = json.loads((args.root / "server.json").read_text()) if (args.root / "server.json").is_file() else {}
    server = Server(
        args.root, args.port or saved.get("port", 5000), args.pg_port or saved.get("pg_port", 5433), args.host
    )
    if args.command == "start":
        server.start()
    elif args.command == "stop":
        server.stop()
    else:
        return server.status()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
