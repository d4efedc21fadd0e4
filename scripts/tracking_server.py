"""An MLflow tracking server on PostgreSQL, for sweeps with many writers or many hosts.

    python scripts/tracking_server.py start [--root .tracking] [--port 5000] [--pg-port 5433]
                                            [--host 127.0.0.1] [--auth] [--allowed-hosts NAME,...]
    python scripts/tracking_server.py status
    python scripts/tracking_server.py stop

``start`` initialises a PostgreSQL cluster in ``ROOT/pgdata`` (Debian's ``postgresql``
package), creates the ``mlflow`` database, runs ``mlflow db upgrade`` on it, and starts
``mlflow server`` with that backend store and proxied artifacts in ``ROOT/artifacts``:
workers send their artifacts through the server and need no shared storage. It then
prints the ``tracking.uri`` to pass to ``python -m advirl``. A running server is left
alone. MLflow's job runner (GenAI scorer jobs, eight processes) is left off
(:func:`server_env`).

**Who may connect.** PostgreSQL listens on 127.0.0.1 only and asks every connection, TCP
or Unix socket, for the password of its one role (``scram-sha-256``; never ``trust``). The
password is generated at the first start and kept in ``ROOT/secrets/pgpass`` (libpq's
password-file format, which the server and this script hand to libpq as ``PGPASSFILE``;
``ROOT/secrets`` is mode 0700, each file in it 0600).
A cluster made by an older version of this script with ``trust`` is given a password and
converted at its next start. ``--auth`` runs MLflow's own authentication (``mlflow
server --app-name basic-auth``, the ``mlflow[auth]`` extra, which the ``cluster`` extra
installs): every request must then carry a user and password, generated at the first
``--auth`` start and written to ``ROOT/secrets/credentials`` as the two environment
variables MLflow's client reads (``set -a; . ROOT/secrets/credentials; set +a``), with
MLflow's user store (``auth.db``) and the key of its CSRF tokens beside it. Without
``--auth`` the MLflow server lets anyone who reaches its port read and write runs, so it
listens on 127.0.0.1 unless ``--host`` says otherwise.

**Other hosts.** ``--host`` is the interface the server binds to. ``0.0.0.0`` binds every
interface and prints the URI by the machine's name; a name or address binds that one. The
host names the URI may use are passed to MLflow as its allowed hosts (it answers 403 to a
request addressed otherwise); ``--allowed-hosts`` adds more (a proxy's name).

**Stopping.** ``server.json`` records the server's PID with its start time and command
line; ``stop`` signals the server's process group only if the record proves that PID is
still the server this script started: a PID above 1 that leads its own process group (not
``stop``'s), with the recorded start time (a PID is reused once its process has gone) and
the recorded command line. A record that does not hold those is an error naming the file.

**The port.** ``start`` refuses a port another process listens on, naming its user and
PID, and takes the server as started only once the socket that answers on the port belongs
to the server's own process group: a local user who took the port first gets neither the
server's place nor, through a client that trusts ``status``, its credentials.

**Files.** The server runs with umask 077: its artifacts (``ROOT/artifacts``), MLflow's user
store and every secret are readable by the user who started it alone (0700 folders, 0600
files), and ``start`` makes those already there so. PostgreSQL keeps ``ROOT/pgdata`` 0700
itself. A first start that fails leaves no half-made
``pgdata``: the cluster is initialised in ``pgdata.partial`` and renamed once made. PostgreSQL
refuses to run as root, so under root its commands run as the ``postgres`` user, who then
owns ``ROOT/pgdata`` (ROOT and its parents must be enterable by it; ``start`` checks).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from advirl.processes import command_line, is_running, start_ticks

DATABASE = "mlflow"
USER = "advirl"
#: MLflow's user under ``--auth``.
AUTH_USER = "advirl"
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


def say(message: str) -> None:
    print(f"tracking-server: {message}", file=sys.stderr, flush=True)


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


#: Seconds ``start`` waits for ``mlflow server`` to answer: 16 s on an idle 2-core machine,
#: more than 60 under a full test suite.
START_WAIT = 180


def server_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` for ``mlflow server``, without MLflow's job runner unless the caller asks for it
    (``MLFLOW_SERVER_ENABLE_JOB_EXECUTION=true``): its eight huey consumers run GenAI scorer
    jobs, which advirl never submits, and took 17 of the 22 s of a start on this machine."""
    return {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"} | env


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path``, readable by its owner only (0600) before its first byte."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # a file that was there keeps its mode through O_TRUNC
    with os.fdopen(fd, "w") as f:
        f.write(text)


@dataclass(frozen=True)
class Listener:
    """A socket listening on a TCP port: who owns it, and the process that holds it (``0``
    where this user cannot see another user's processes)."""

    uid: int
    pid: int


def listeners(port: int) -> list[Listener]:
    """The sockets listening on ``port`` (IPv4 and IPv6, any address), from ``/proc/net``."""
    inodes: dict[int, int] = {}  # socket inode → owner uid
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                fields = line.split()
                local, state, uid, inode = fields[1], fields[3], int(fields[7]), int(fields[9])
                if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                    inodes[inode] = uid
    holders = {inode: 0 for inode in inodes}
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        with contextlib.suppress(OSError):
            for fd in fd_dir.iterdir():
                with contextlib.suppress(OSError):
                    target = os.readlink(fd)
                    if target.startswith("socket:[") and int(target[8:-1]) in holders:
                        holders[int(target[8:-1])] = int(fd_dir.parent.name)
    return [Listener(inodes[inode], pid) for inode, pid in holders.items()]


def describe(found: list[Listener]) -> str:
    """Who holds a port, for a message: user and PID of each listening socket."""

    def who(listener: Listener) -> str:
        try:
            user = pwd.getpwuid(listener.uid).pw_name
        except KeyError:
            user = f"uid {listener.uid}"
        process = f"pid {listener.pid}" if listener.pid else "a process this user cannot see"
        return f"{process} of user {user}"

    return ", ".join(dict.fromkeys(who(listener) for listener in found)) or "nobody"


def _process_group(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except OSError:
        return None


class Server:
    def __init__(
        self,
        root: Path,
        port: int,
        pg_port: int,
        host: str = "127.0.0.1",
        auth: bool = False,
        allowed_hosts: tuple[str, ...] = (),
    ):
        self.root = root.resolve()
        self.pgdata, self.artifacts = self.root / "pgdata", self.root / "artifacts"
        # Passwords, keys and MLflow's user store, in a folder only its owner can enter.
        self.secrets = self.root / "secrets"
        self.state, self.pgpass = self.root / "server.json", self.secrets / "pgpass"
        self.credentials, self.auth_ini = self.secrets / "credentials", self.secrets / "auth.ini"  # --auth
        self.port, self.pg_port, self.host, self.auth = port, pg_port, host, auth
        self.extra_hosts = allowed_hosts

    # --- names ---

    @property
    def public_name(self) -> str:
        """The host name the URI uses: the machine's for a wildcard binding, else the bound one."""
        if self.host in ("0.0.0.0", "::", ""):
            return socket.getfqdn()
        return "127.0.0.1" if self.host in LOCAL_HOSTS else self.host

    @property
    def uri(self) -> str:
        return f"http://{self.public_name}:{self.port}"

    def allowed_hosts(self) -> list[str]:
        """The Host headers MLflow accepts: the URI's, the machine's names and addresses for a
        wildcard binding, the loopback, and ``--allowed-hosts``; each bare and with the port."""
        names = {*LOCAL_HOSTS, self.public_name, *self.extra_hosts}
        if self.host in ("0.0.0.0", "::", ""):
            names |= {socket.gethostname(), socket.getfqdn()}
            with contextlib.suppress(OSError):
                names |= {info[4][0] for info in socket.getaddrinfo(socket.gethostname(), None)}
        bracketed = {f"[{n}]" if ":" in n else n for n in names}
        return sorted(bracketed | {f"{n}:{self.port}" for n in bracketed})

    @property
    def backend(self) -> str:
        # psycopg2 by name: SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3. No password
        # in the URI (it would show in `ps`): libpq reads it from PGPASSFILE.
        return f"postgresql+psycopg2://{USER}@127.0.0.1:{self.pg_port}/{DATABASE}"

    def env(self) -> dict[str, str]:
        """The environment of every libpq client this script starts (psql, mlflow)."""
        env = os.environ | {"PGPASSFILE": str(self.pgpass)}
        if self.auth:
            env["MLFLOW_AUTH_CONFIG_PATH"] = str(self.auth_ini)
            env["MLFLOW_FLASK_SERVER_SECRET_KEY"] = self._flask_secret()
        return env

    def _flask_secret(self) -> str:
        """The key of the auth app's CSRF tokens, made once (it must outlive a restart)."""
        path = self.secrets / "flask_secret"
        if not path.is_file():
            write_private(path, secrets.token_hex(32))
        return path.read_text().strip()

    # --- PostgreSQL ---

    def postgres_running(self) -> bool:
        status = subprocess.run(as_pg_user([pg_bin("pg_ctl"), "status", "-D", str(self.pgdata)]), capture_output=True)
        return status.returncode == 0

    def _check_enterable(self) -> None:
        """Under root, the postgres user must be able to enter ROOT (and so its parents)."""
        if os.geteuid() != 0:
            return
        probe = subprocess.run(["runuser", "-u", "postgres", "--", "test", "-x", str(self.root)])
        if probe.returncode != 0:
            blocked = next((p for p in reversed(self.root.parents) if not (p.stat().st_mode & 0o001)), self.root)
            sys.exit(
                f"tracking-server: the postgres user cannot enter {self.root} ({blocked} is mode "
                f"{oct(blocked.stat().st_mode & 0o777)}); choose a --root it can reach, or chmod o+x {blocked}"
            )

    def _initdb(self) -> None:
        """A new cluster with a generated password, made in ``pgdata.partial`` and renamed."""
        partial = self.root / "pgdata.partial"
        shutil.rmtree(partial, ignore_errors=True)  # a start that failed before
        if self.pgdata.is_dir() and not (self.pgdata / "PG_VERSION").exists():
            say(f"removing {self.pgdata}, left empty by a start that failed")
            shutil.rmtree(self.pgdata)
        password = secrets.token_urlsafe(24)
        partial.mkdir()
        scratch = Path(tempfile.mkdtemp(prefix="advirl-pw-"))
        try:
            pwfile = scratch / "pw"
            write_private(pwfile, password + "\n")
            if os.geteuid() == 0:
                scratch.chmod(0o711)
                for path in (partial, pwfile):
                    shutil.chown(path, "postgres", "postgres")
            run(
                as_pg_user(
                    [
                        pg_bin("initdb"),
                        "-D",
                        str(partial),
                        "-U",
                        USER,
                        "-E",
                        "UTF8",
                        f"--pwfile={pwfile}",
                        "--auth-local=scram-sha-256",
                        "--auth-host=scram-sha-256",
                    ]
                )
            )
        except BaseException:
            shutil.rmtree(partial, ignore_errors=True)
            raise
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        self._write_pgpass(password)
        partial.rename(self.pgdata)

    def _write_pgpass(self, password: str) -> None:
        write_private(self.pgpass, f"127.0.0.1:*:*:{USER}:{password}\nlocalhost:*:*:{USER}:{password}\n")

    def _hba(self) -> Path:
        return self.pgdata / "pg_hba.conf"

    def _secure_legacy_cluster(self) -> None:
        """A cluster an older version made with ``trust``: give the role a password, then ask for it."""
        lines = self._hba().read_text().splitlines()
        if not any(line.split()[-1:] == ["trust"] for line in lines if line.strip() and not line.startswith("#")):
            return
        say(f"{self.pgdata} trusts every local connection: setting a password and asking for it from now on")
        password = secrets.token_urlsafe(24)
        # On standard input, not the command line (which other users see in /proc).
        sql = f"SET password_encryption = 'scram-sha-256';\nALTER ROLE {USER} WITH PASSWORD '{password}';\n"
        psql = self._psql("postgres", "-v", "ON_ERROR_STOP=1", "-f", "-")
        altered = subprocess.run(psql, input=sql, capture_output=True, text=True)
        if altered.returncode != 0:
            sys.exit(f"tracking-server: could not set the password of role {USER}: {altered.stderr.strip()}")
        self._write_pgpass(password)
        secured = [
            " ".join([*line.split()[:-1], "scram-sha-256"]) if line.split()[-1:] == ["trust"] else line
            for line in lines
        ]
        self._hba().write_text("\n".join(secured) + "\n")  # the file keeps its owner (postgres under root)
        run(as_pg_user([pg_bin("pg_ctl"), "reload", "-D", str(self.pgdata)]))

    def _psql(self, database: str, *args: str) -> list[str]:
        """psql as the server's user over TCP, with its password from the pgpass file, and ``args``."""
        return [pg_bin("psql"), "-h", "127.0.0.1", "-p", str(self.pg_port), "-U", USER, "-d", database, "-w", *args]

    # --- the MLflow server ---

    def _saved(self) -> dict:
        if not self.state.is_file():
            return {}
        try:
            saved = json.loads(self.state.read_text())
        except (ValueError, OSError) as err:
            sys.exit(f"tracking-server: {self.state} is not a record this script wrote ({err}); remove it")
        if not isinstance(saved, dict):
            sys.exit(f"tracking-server: {self.state} is not a record this script wrote ({saved!r}); remove it")
        return saved

    def server_pid(self) -> int | None:
        """The recorded server's PID, if the record proves that process is the server this
        script started (module docstring, "Stopping"); ``None`` if no server is recorded or
        its process has gone.

        Raises:
            SystemExit: ``server.json`` is malformed, naming the file and what is wrong.
        """
        saved = self._saved()
        pid, started, command = saved.get("pid"), saved.get("started"), saved.get("command")
        if pid is None:
            return None
        problem = (
            "its pid is not a process id above 1"
            if not (type(pid) is int and pid > 1)
            else "it has no start time"
            if type(started) is not int
            else "it has no command line"
            if not (isinstance(command, list) and command and all(isinstance(c, str) for c in command))
            else None
        )
        if problem is not None:
            sys.exit(
                f"tracking-server: {self.state} is not a record this script wrote ({problem}: {saved}); "
                "stop the server by hand if one runs, then remove the file"
            )
        if not is_running(pid, started) or command_line(pid) != command:
            return None
        if pid == os.getpgrp() or _process_group(pid) != pid:  # the server leads a group of its own
            return None
        return pid

    def listeners(self) -> list[Listener]:
        """Who listens on the server's port, on any interface."""
        return listeners(self.port)

    def answers_for_itself(self, pid: int) -> bool:
        """Whether every socket listening on the port belongs to the server's process group,
        and one does (not a process that took the port before it)."""
        found = self.listeners()
        return bool(found) and all(_process_group(listener.pid) == pid for listener in found)

    def healthy(self) -> bool:
        """Whether the server answers where it listens (the loopback, for a wildcard binding)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "", *LOCAL_HOSTS) else self.host
        host = f"[{host}]" if ":" in host else host
        try:
            with urllib.request.urlopen(f"http://{host}:{self.port}/health", timeout=2) as response:
                return response.status == 200
        except OSError:
            return False

    def _auth_config(self) -> None:
        """MLflow's basic-auth settings and the admin user's credentials, made once."""
        if not self.credentials.is_file():
            write_private(
                self.credentials,
                f"MLFLOW_TRACKING_USERNAME={AUTH_USER}\nMLFLOW_TRACKING_PASSWORD={secrets.token_urlsafe(24)}\n",
            )
        password = dict(line.split("=", 1) for line in self.credentials.read_text().split())["MLFLOW_TRACKING_PASSWORD"]
        write_private(
            self.auth_ini,
            "\n".join(
                [
                    "[mlflow]",
                    "default_permission = NO_PERMISSIONS",
                    f"database_uri = sqlite:///{self.secrets / 'auth.db'}",
                    f"admin_username = {AUTH_USER}",
                    f"admin_password = {password}",
                    "authorization_function = mlflow.server.auth:authenticate_request_basic_auth",
                    "auth_cache_ttl_seconds = 60",  # a password hash checked once a minute, not on every request
                ]
            )
            + "\n",
        )

    def start(self) -> None:
        if self.server_pid() is None and (taken := self.listeners()):  # before any work
            sys.exit(f"tracking-server: port {self.port} is taken by {describe(taken)}; stop it, or use another --port")
        first = not (self.pgdata / "PG_VERSION").exists()
        if first:
            say(f"first start in {self.root}: initialising PostgreSQL and MLflow's schema (15-30 s)")
        self.root.mkdir(parents=True, exist_ok=True)
        self.artifacts.mkdir(mode=0o700, exist_ok=True)
        self.secrets.mkdir(mode=0o700, exist_ok=True)
        self._check_enterable()
        if first:
            self._initdb()
        if not self.postgres_running():
            options = f"-c listen_addresses=127.0.0.1 -p {self.pg_port} -k {self.pgdata}"
            log = self.pgdata / "postgres.log"
            run(as_pg_user([pg_bin("pg_ctl"), "start", "-w", "-D", str(self.pgdata), "-l", str(log), "-o", options]))
        self._secure_legacy_cluster()
        exists = run(
            self._psql("postgres", "-tAc", f"SELECT 1 FROM pg_database WHERE datname = '{DATABASE}'"), env=self.env()
        )
        if exists.stdout.strip() != "1":
            run(
                [pg_bin("createdb"), "-h", "127.0.0.1", "-p", str(self.pg_port), "-U", USER, "-w", DATABASE],
                env=self.env(),
            )
        mlflow = str(Path(sys.executable).with_name("mlflow"))
        self._make_private()
        if self.server_pid() is None:
            if self.auth:
                self._auth_config()
            run([mlflow, "db", "upgrade", self.backend], env=self.env())
            # As `python -m mlflow`, so that its command line in /proc is exactly this list.
            command = [
                sys.executable,
                "-m",
                "mlflow",
                "server",
                "--backend-store-uri",
                self.backend,
                "--artifacts-destination",
                self.artifacts.as_uri(),
                "--host",
                self.host,
                "--port",
                str(self.port),
                "--allowed-hosts",
                ",".join(self.allowed_hosts()),
                *(["--app-name", "basic-auth"] if self.auth else []),
            ]
            log = open(self.root / "mlflow-server.log", "ab")  # noqa: SIM115 (the server's, for its life)
            server = subprocess.Popen(
                command,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env=server_env(self.env()),
                umask=0o077,
            )
            record = self._settings(pid=server.pid, started=start_ticks(server.pid), command=command)
            self.state.write_text(json.dumps(record))
            deadline = time.monotonic() + START_WAIT
            while not (self.healthy() and self.answers_for_itself(server.pid)):
                taken = [listener for listener in self.listeners() if _process_group(listener.pid) != server.pid]
                if server.poll() is not None or time.monotonic() > deadline or taken:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(server.pid, signal.SIGKILL)  # never a server left running unrecorded
                    self.state.write_text(json.dumps(self._settings(pid=None)))
                    why = f"port {self.port} was taken by {describe(taken)}" if taken else "it did not start"
                    sys.exit(f"tracking-server: mlflow server: {why}; see {self.root / 'mlflow-server.log'}")
                time.sleep(0.3)
        else:
            running = self._saved()
            if (running.get("host"), bool(running.get("auth"))) != (self.host, self.auth):
                say(
                    f"a server is running in {self.root} with --host {running.get('host')} and "
                    f"{'--auth' if running.get('auth') else 'no --auth'}; stop it to start it otherwise"
                )
                self.host, self.auth = running.get("host") or "127.0.0.1", bool(running.get("auth"))
        if self.host not in LOCAL_HOSTS and not self.auth:
            say(
                f"the server listens on {self.host} without --auth: anyone who reaches port {self.port} "
                "can read and write every run"
            )
        if self.auth:
            say(f"every request needs the credentials in {self.credentials}: set -a; . {self.credentials}; set +a")
        print(f"tracking.uri={self.uri}")

    def _make_private(self) -> None:
        """Artifacts and secrets readable by their owner alone: folders 0700, files 0600 (what
        an older version of this script, or a server without umask 077, left open)."""
        for top in (self.artifacts, self.secrets):
            top.chmod(0o700)
            for folder, subfolders, files in os.walk(top):
                for name in subfolders:
                    Path(folder, name).chmod(0o700)
                for name in files:
                    Path(folder, name).chmod(0o600)

    def _settings(self, **state: object) -> dict:
        """What ``server.json`` keeps: the ports and flags the next start uses, and the server's process."""
        return {"port": self.port, "pg_port": self.pg_port, "host": self.host, "auth": self.auth} | state

    def stop(self) -> None:
        saved = self._saved()
        pid = self.server_pid()
        if pid is not None:
            for sig, wait in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):  # the server and its workers
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pid, sig)
                deadline = time.monotonic() + wait
                while self.server_pid() is not None and time.monotonic() < deadline:
                    time.sleep(0.2)
                if self.server_pid() is None:
                    break
        elif saved.get("pid") is not None and is_running(saved["pid"], None):
            say(
                f"{self.state} names pid {saved['pid']}, which is not the server this script started "
                "(that one has exited, and its PID now belongs to another process): not signalling it"
            )
        if not self.root.is_dir():
            print("tracking server: nothing here to stop")
            return
        self.state.write_text(json.dumps(self._settings(pid=None)))
        if (self.pgdata / "PG_VERSION").exists() and self.postgres_running():
            run(as_pg_user([pg_bin("pg_ctl"), "stop", "-w", "-m", "fast", "-D", str(self.pgdata)]))
        print("tracking server stopped")

    def status(self) -> int:
        postgres = (self.pgdata / "PG_VERSION").exists() and self.postgres_running()
        pid = self.server_pid()
        server = pid is not None and self.healthy() and self.answers_for_itself(pid)
        auth = "with --auth" if self._saved().get("auth") else "without authentication"
        print(f"postgres: {'running' if postgres else 'stopped'} (127.0.0.1:{self.pg_port}, {self.pgdata})")
        print(f"mlflow server: {'running' if server else 'stopped'} ({self.uri}, {auth})")
        if server:
            print(f"tracking.uri={self.uri}")
        return 0 if postgres and server else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=("start", "stop", "status"))
    parser.add_argument("--root", type=Path, default=Path(".tracking"), help="data directory (default .tracking)")
    parser.add_argument("--port", type=int, default=None, help="mlflow server port (default 5000)")
    parser.add_argument("--pg-port", type=int, default=None, help="PostgreSQL port (default 5433)")
    parser.add_argument("--host", default=None, help="the server's interface (default 127.0.0.1; 0.0.0.0: all)")
    parser.add_argument("--auth", action="store_true", help="MLflow's basic authentication (mlflow[auth])")
    parser.add_argument("--allowed-hosts", default="", help="more host names the server answers to, comma-separated")
    args = parser.parse_args(argv)
    saved = Server(args.root, 0, 0)._saved()  # the ports and flags of the last start, for those not given
    server = Server(
        args.root,
        args.port or saved.get("port", 5000),
        args.pg_port or saved.get("pg_port", 5433),
        args.host or saved.get("host") or "127.0.0.1",
        args.auth or bool(saved.get("auth")),
        tuple(h for h in args.allowed_hosts.split(",") if h),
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
