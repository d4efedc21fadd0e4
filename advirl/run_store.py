"""Runs on a SQLite store, read and written without MLflow's ORM: a point's run in one
transaction, a sweep's runs in four queries, and the sweep's parent run and experiment
without importing MLflow at all.

A point's run is written once, complete, after the point is computed. Through the
client, one run costs a create, a batch of params, metrics and tags, and a terminate:
four transactions of SQLAlchemy ORM work (docs/performance.md, "Writing runs"). On a SQLite store (a
``sqlite:`` tracking URI) :class:`RunStore` instead inserts runs in one transaction of
plain INSERTs into MLflow's own tables (created and migrated by MLflow itself), rows
exactly as the client writes them: the run, its tags with ``mlflow.runName``, its params,
and each metric in both ``metrics`` and ``latest_metrics``; and it copies a run's
artifacts into a local artifact root itself. That path imports neither MLflow nor
SQLAlchemy (seconds of imports in every sweep worker).

It does so only on a store whose schema revision (``alembic_version``) is one of
:data:`VERIFIED_SCHEMAS`, the revisions of the MLflow releases ``tests/test_run_store.py``
checked row for row; on any other it says so once and writes through MLflow's client,
which migrates or refuses the store as MLflow decides. It refuses an experiment that is
not active, as the client does. A run's artifacts are copied before its rows are
inserted, and removed again if the transaction fails, so a failed write leaves neither
a run without artifacts nor artifacts without a run (a process killed between the two
leaves a folder no run names). Any other store (a tracking server, ``http[s]:``, or a
database this is not tested on) gets the client's calls, one run at a time, as does an
artifact root that is not a local folder.

The launching process of a sweep needs the experiment (got or created), the sweeps running
in it, its parent run (created RUNNING, its tags and counts, then ended) and its artifacts
(the report): :class:`RunStore` does each with plain SQL on a verified store, as MLflow's
SQL store does it (``tests/test_run_store.py`` compares them with the client's), so that a
sweep on SQLite imports neither MLflow nor SQLAlchemy unless it draws its report.

Reading a sweep's runs back through ``mlflow.search_runs`` loads every run as ORM objects
(most of an end-of-sweep report's time); :func:`search_finished` reads the same
columns with four plain queries, on the same verified schemas.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import shutil
import sqlite3
import time
import urllib.parse
import urllib.request
import uuid
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from advirl import tracking
from advirl.adapters.mlflow import join_uri, upload_artifacts

if TYPE_CHECKING:
    import pandas as pd
    from mlflow.tracking import MlflowClient
    from sqlalchemy.engine import Engine

#: MLflow stores a NaN metric as 0 with ``is_nan``, and ±inf as the largest float.
LARGEST = 1.7976931348623157e308
#: Tracking URIs whose database the writer inserts into directly (the tested ones).
DATABASES = ("sqlite:",)
#: MLflow's schema revisions (``alembic_version``) whose tables the direct writer and reader
#: were checked on, row for row against MLflow's client, with the releases that create them.
VERIFIED_SCHEMAS = {
    "1b5f0d9ad7c1": "3.10",
    "7d34483879f0": "3.12",
    "da6fb0208061": "3.13",
    "b7e4c1a90f23": "3.14",
    "6f8d9c3b2a1e": "3.15",
    "b7e2c1a4d9f3": "3.16",
    "dc11669786a5": "3.17",
    "f4a9b2c7d1e6": "3.18",
}

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass
class RunRecord:
    """One run, ready to be written: a finished (or failed) point's, or a sweep's parent
    (``RUNNING``, no end time yet)."""

    experiment_id: str
    name: str
    start_ms: int
    end_ms: int | None
    status: str
    tags: dict[str, str]
    params: dict[str, str]
    metrics: dict[str, float]
    artifacts: Path | None = None
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex)


def _metric_value(value: float) -> tuple[bool, float]:
    if math.isnan(value):
        return True, 0.0
    if math.isinf(value):
        return False, LARGEST if value > 0 else -LARGEST
    return False, float(value)


@functools.cache
def _engine(uri: str) -> Engine:
    import sqlalchemy

    # Reads wait up to a minute for a worker's transaction instead of failing at once.
    return sqlalchemy.create_engine(uri, connect_args={"timeout": 60}, poolclass=sqlalchemy.pool.NullPool)


def local_folder(location: str) -> Path | None:
    """The folder of a local artifact location (a ``file:`` URI or a plain path), else ``None``."""
    parsed = urllib.parse.urlparse(location)
    if parsed.scheme == "file" and parsed.netloc in ("", "localhost") and not parsed.query:
        return Path(urllib.request.url2pathname(parsed.path))
    return Path(location) if not parsed.scheme else None


def schema_revision(uri: str) -> str | None:
    """The MLflow schema revision of a SQLite store, ``None`` where it has none (yet)."""
    path = tracking.sqlite_file(uri)
    if not path.is_file():
        return None
    with contextlib.closing(sqlite3.connect(path, timeout=60)) as db:
        try:
            found = db.execute("SELECT version_num FROM alembic_version").fetchone()
        except sqlite3.OperationalError:  # no such table: MLflow has not set the store up
            return None
    return found[0] if found else None


@functools.cache
def verified(uri: str) -> bool:
    """Whether ``uri`` is a SQLite store of a :data:`VERIFIED_SCHEMAS` revision; says once
    per process and store why not, when it is SQLite."""
    if not uri.startswith(DATABASES):
        return False
    revision = schema_revision(uri)
    if revision in VERIFIED_SCHEMAS:
        return True
    log.warning(
        "advirl: the store %s has MLflow schema revision %s, not one advirl's direct writer was checked on "
        "(%s); writing through MLflow's client instead",
        uri,
        revision,
        ", ".join(f"{k} of MLflow {v}" for k, v in VERIFIED_SCHEMAS.items()),
    )
    return False


@dataclass(frozen=True)
class StoredRun:
    """A run as a sweep's launcher reads it back: its id, start time and tags."""

    run_id: str
    start_time: int
    tags: dict[str, str]


class RunStore:
    """The runs of the store at ``uri``: :class:`RunRecord` s written, a sweep's parent run
    and experiment kept (module docstring)."""

    def __init__(self, uri: str, outage: float = 120.0):
        self.uri, self.outage = uri, outage
        self._db: sqlite3.Connection | None = None
        self._db_pid = 0

    def _served(self, call: Callable[[], T]) -> T:
        """A call of MLflow's client, retried while a tracking server does not answer, for up
        to :attr:`outage` seconds (:func:`advirl.tracking.retry_unreachable`)."""
        return tracking.retry_unreachable(call, self.uri, self.outage)

    @functools.cached_property
    def direct(self) -> bool:
        """Whether runs go straight into the database (else through MLflow's client)."""
        return verified(self.uri)

    @functools.cached_property
    def client(self) -> MlflowClient:
        from mlflow.tracking import MlflowClient

        return MlflowClient(self.uri)

    def _connect(self) -> sqlite3.Connection:
        """This process's connection to the store, opened once: opening one reads MLflow's
        whole schema (some 80 tables), which took a fifth of a run's write. Its rollback
        journal is kept between transactions (``PERSIST``, this connection's setting) instead
        of created and deleted each time; durability is SQLite's default (``synchronous=FULL``)."""
        if self._db is None or self._db_pid != os.getpid():
            # Wait up to a minute for another worker's transaction; retry_locked then retries.
            self._db, self._db_pid = sqlite3.connect(tracking.sqlite_file(self.uri), timeout=60), os.getpid()
            if self._db.execute("PRAGMA journal_mode").fetchone()[0] == "delete":  # a WAL store stays one
                self._db.execute("PRAGMA journal_mode=PERSIST")
        return self._db

    @functools.cache  # noqa: B019 (one store object per store and process)
    def _artifact_root(self, experiment_id: str) -> str:
        if not self.direct:
            return self._served(lambda: self.client.get_experiment(experiment_id).artifact_location)
        query = "SELECT artifact_location FROM experiments WHERE experiment_id = ?"
        with self._connect() as db:
            found = db.execute(query, (int(experiment_id),)).fetchone()
        if found is None:
            raise ValueError(f"experiment {experiment_id}: not in the store at {self.uri}")
        return found[0]

    def artifact_uri(self, record: RunRecord) -> str:
        """``<experiment's artifact root>/<run id>/artifacts``, as MLflow's ``create_run`` makes it."""
        root = self._artifact_root(record.experiment_id)
        if local_folder(root) is not None:
            return f"{root.rstrip('/')}/{record.run_id}/artifacts"
        return join_uri(root, record.run_id, "artifacts")

    def write(self, records: list[RunRecord]) -> None:
        """Write every record: on a verified SQLite store, artifacts first, then all runs
        in one transaction (the artifacts removed again if it fails); else run by run
        through the client (which assigns the run ids)."""
        if not records:
            return
        # A run whose artifacts go to a remote root (an experiment made elsewhere) takes the
        # client's path, which uploads them once its run exists.
        remote = [r for r in records if not self.direct or local_folder(self._artifact_root(r.experiment_id)) is None]
        for record in remote:
            self._write_through_client(record)
        records = [r for r in records if r not in remote]
        if not records:
            return
        copied: list[Path] = []
        try:
            for record in records:
                if record.artifacts is not None:
                    copied += self._copy_artifacts(record)
            rows = self._rows(records)
            tracking.retry_locked(functools.partial(self._insert, rows))
        except BaseException:
            for folder in copied:
                shutil.rmtree(folder, ignore_errors=True)
            raise

    def _copy_artifacts(self, record: RunRecord) -> list[Path]:
        """Copy a record's artifacts into its local artifact folder; returns the run's folder
        if this made it."""
        assert record.artifacts is not None
        folder = local_folder(self.artifact_uri(record))
        assert folder is not None  # write() sends remote roots through the client
        made = [] if folder.parent.exists() else [folder.parent]  # <root>/<run id>
        try:
            # As MLflow's local artifact repository copies: folders made afresh (with the
            # umask's permissions, not those of the temporary folder), files with their own.
            for parent, _, files in os.walk(record.artifacts):
                into = folder / Path(parent).relative_to(record.artifacts)
                into.mkdir(parents=True, exist_ok=True)
                for name in files:
                    shutil.copy2(Path(parent, name), into / name)
        except BaseException:
            for path in made:
                shutil.rmtree(path, ignore_errors=True)
            raise
        return made

    def _insert(self, rows: dict[str, list[dict[str, Any]]]) -> None:
        with self._connect() as db:  # one transaction: committed, or rolled back on any error
            experiments = sorted({row["experiment_id"] for row in rows["runs"]})
            marks = ", ".join("?" * len(experiments))
            stages = dict(
                db.execute(
                    f"SELECT experiment_id, lifecycle_stage FROM experiments WHERE experiment_id IN ({marks})",
                    experiments,
                ).fetchall()
            )
            for experiment in experiments:  # as MLflow's client refuses a run in a deleted experiment
                stage = stages.get(experiment, "missing")
                if stage != "active":
                    raise ValueError(
                        f"experiment {experiment} must be in the 'active' state to take runs, it is {stage}; "
                        f"restore it (mlflow experiments restore --experiment-id {experiment}) "
                        "or use another tracking.experiment"
                    )
            for table, values in rows.items():  # runs first: the others refer to them
                if values:
                    columns = list(values[0])
                    names, marks = ", ".join(columns), ", ".join(f":{c}" for c in columns)
                    db.executemany(f"INSERT INTO {table} ({names}) VALUES ({marks})", values)

    def _rows(self, records: list[RunRecord]) -> dict[str, list[dict[str, Any]]]:
        rows: dict[str, list[dict[str, Any]]] = {k: [] for k in ("runs", "tags", "params", "metrics")}
        now = int(time.time() * 1000)
        for r in records:
            rows["runs"].append(
                dict(
                    run_uuid=r.run_id,
                    name=r.name,
                    source_type="UNKNOWN",
                    source_name="",
                    entry_point_name="",
                    user_id="unknown",
                    status=r.status,
                    start_time=r.start_ms,
                    end_time=r.end_ms,
                    deleted_time=None,
                    source_version="",
                    lifecycle_stage="active",
                    artifact_uri=self.artifact_uri(r),
                    experiment_id=int(r.experiment_id),
                )
            )
            tags = r.tags | {"mlflow.runName": r.name}
            rows["tags"] += [dict(key=k, value=str(v), run_uuid=r.run_id) for k, v in tags.items()]
            rows["params"] += [dict(key=k, value=str(v), run_uuid=r.run_id) for k, v in r.params.items()]
            for key, value in r.metrics.items():
                is_nan, stored = _metric_value(value)
                rows["metrics"].append(
                    dict(key=key, value=stored, timestamp=now, step=0, is_nan=is_nan, run_uuid=r.run_id)
                )
        rows["latest_metrics"] = rows["metrics"]
        return rows

    def _write_through_client(self, record: RunRecord) -> None:
        # Each call retried on its own: one that went through is not made twice.
        client = self.client
        run = self._served(
            lambda: tracking.retry_locked(
                lambda: client.create_run(
                    record.experiment_id, start_time=record.start_ms, tags=record.tags, run_name=record.name
                )
            )
        )
        record.run_id = run.info.run_id
        self._served(lambda: tracking.log_batch(client, record.run_id, params=record.params, metrics=record.metrics))
        if record.artifacts is not None:
            artifacts = record.artifacts
            self._served(lambda: upload_artifacts(client, record.run_id, run.info.artifact_uri, artifacts, self.uri))
        if record.status != "RUNNING":
            self._served(
                lambda: tracking.retry_locked(
                    lambda: client.set_terminated(record.run_id, status=record.status, end_time=record.end_ms)
                )
            )

    # --- a sweep's experiment and parent run ---

    def experiment_id(self, name: str) -> str:
        """The experiment's id, created if missing (tagged :data:`advirl.tracking.EXPERIMENT_TAGS`;
        an experiment made before advirl tagged them gets each tag it lacks), safe when two
        processes race to create it."""
        if not self.direct:
            return self._served(lambda: tracking.experiment_id(self.client, name, self.uri))
        location = tracking.artifact_location(self.uri, name)

        def get_or_create() -> str:
            with self._connect() as db:
                found = db.execute("SELECT experiment_id FROM experiments WHERE name = ?", (name,)).fetchone()
                if found is None:
                    now = int(time.time() * 1000)
                    try:
                        made = db.execute(
                            "INSERT INTO experiments (name, artifact_location, lifecycle_stage, creation_time, "
                            "last_update_time) VALUES (?, ?, 'active', ?, ?)",
                            (name, location, now, now),
                        )
                    except sqlite3.IntegrityError:  # another process made it first
                        db.rollback()
                        found = db.execute("SELECT experiment_id FROM experiments WHERE name = ?", (name,)).fetchone()
                    else:
                        found = (made.lastrowid,)
                db.executemany(  # the key is the table's key with the experiment: a tag it has stays
                    "INSERT OR IGNORE INTO experiment_tags (key, value, experiment_id) VALUES (?, ?, ?)",
                    [(key, value, found[0]) for key, value in tracking.EXPERIMENT_TAGS.items()],
                )
            return str(found[0])

        return tracking.retry_locked(get_or_create)

    def start_run(self, experiment_id: str, name: str, tags: dict[str, str]) -> StoredRun:
        """A new run, RUNNING from now (a sweep's parent)."""
        record = RunRecord(experiment_id, name, int(time.time() * 1000), None, "RUNNING", dict(tags), {}, {})
        self.write([record])
        return StoredRun(record.run_id, record.start_ms, {**tags, "mlflow.runName": name})

    def running_sweeps(self, experiment_id: str) -> list[StoredRun]:
        """The experiment's active RUNNING sweep parents (tag ``advirl.sweep = true``), with their tags."""
        if not self.direct:
            running = "tags.advirl.sweep = 'true' and attributes.status = 'RUNNING'"
            found = self._served(lambda: tracking.search_all(self.client, experiment_id, running))
            return [StoredRun(r.info.run_id, r.info.start_time, dict(r.data.tags)) for r in found]
        query = (
            "SELECT r.run_uuid, r.start_time, t.key, t.value FROM runs r "
            "JOIN tags s ON s.run_uuid = r.run_uuid AND s.key = 'advirl.sweep' AND s.value = 'true' "
            "JOIN tags t ON t.run_uuid = r.run_uuid "
            "WHERE r.experiment_id = ? AND r.status = 'RUNNING' AND r.lifecycle_stage = 'active'"
        )
        with self._connect() as db:
            rows = tracking.retry_locked(lambda: db.execute(query, (int(experiment_id),)).fetchall())
        runs: dict[str, StoredRun] = {}
        for run_id, start_time, key, value in rows:
            runs.setdefault(run_id, StoredRun(run_id, start_time, {})).tags[key] = value
        return list(runs.values())

    def set_tags(self, run_id: str, tags: Mapping[str, str]) -> None:
        """Set (or replace) tags of a run."""
        self.log(run_id, tags=tags)

    def log(
        self, run_id: str, metrics: Mapping[str, float] | None = None, tags: Mapping[str, str] | None = None
    ) -> None:
        """Log metrics (at step 0, now) and set tags of a run, in one write."""
        if not self.direct:
            self._served(lambda: tracking.log_batch(self.client, run_id, metrics=metrics, tags=tags))
            return
        now = int(time.time() * 1000)
        rows = [(key, *_metric_value(value)[::-1], now, run_id) for key, value in (metrics or {}).items()]

        def write() -> None:
            with self._connect() as db:
                self._check_active(db, run_id)
                db.executemany(
                    "INSERT INTO tags (key, value, run_uuid) VALUES (?, ?, ?) "
                    "ON CONFLICT (key, run_uuid) DO UPDATE SET value = excluded.value",
                    [(key, str(value), run_id) for key, value in (tags or {}).items()],
                )
                db.executemany(
                    "INSERT INTO metrics (key, value, is_nan, timestamp, step, run_uuid) VALUES (?, ?, ?, ?, 0, ?)",
                    rows,
                )
                # The latest value of a metric is the one of the largest (step, timestamp, value), as MLflow keeps it.
                db.executemany(
                    "INSERT INTO latest_metrics (key, value, is_nan, timestamp, step, run_uuid) "
                    "VALUES (?, ?, ?, ?, 0, ?) ON CONFLICT (key, run_uuid) DO UPDATE SET value = excluded.value, "
                    "is_nan = excluded.is_nan, timestamp = excluded.timestamp, step = excluded.step "
                    "WHERE (excluded.step, excluded.timestamp, excluded.value) >= (step, timestamp, value)",
                    rows,
                )

        tracking.retry_locked(write)

    def end_run(self, run_id: str, status: str) -> None:
        """End a run ``FINISHED`` or ``FAILED``, now."""
        if not self.direct:
            self._served(lambda: tracking.retry_locked(lambda: self.client.set_terminated(run_id, status=status)))
            return

        def write() -> None:
            with self._connect() as db:
                self._check_active(db, run_id)
                db.execute(
                    "UPDATE runs SET status = ?, end_time = ? WHERE run_uuid = ?",
                    (status, int(time.time() * 1000), run_id),
                )

        tracking.retry_locked(write)

    def close_failed(self, run_id: str, error: str) -> None:
        """End a run FAILED with ``error`` in its ``error`` tag."""
        self.set_tags(run_id, {"error": error[:5000]})
        self.end_run(run_id, "FAILED")

    def log_artifacts(self, run_id: str, folder: Path, artifact_path: str) -> None:
        """Copy a folder's files to the run's artifacts under ``artifact_path``."""
        if self.direct:
            with self._connect() as db:
                found = db.execute("SELECT artifact_uri FROM runs WHERE run_uuid = ?", (run_id,)).fetchone()
            into = local_folder(found[0]) if found else None
            if into is not None:
                shutil.copytree(folder, into / artifact_path, dirs_exist_ok=True)
                return
        self._served(lambda: self.client.log_artifacts(run_id, str(folder), artifact_path=artifact_path))

    def finished(self, experiment_id: str) -> dict[str, str]:
        """``{config hash: run id}`` of the experiment's active FINISHED runs."""
        found = finished_hashes(self.uri, experiment_id)
        return found if found is not None else self._served(lambda: tracking.finished_runs(self.client, experiment_id))

    def job_runs(self, parent_id: str, experiment_id: str, nums: Collection[int]) -> dict[int, tuple[str, str]]:
        """``{job number: (run id, status)}`` of the child runs of the sweep ``parent_id`` for the
        jobs ``nums``: what a task that died or was cancelled wrote before it ended. Plain
        queries on a verified SQLite store, the client's search elsewhere."""
        wanted = {str(num) for num in nums}
        if not wanted:
            return {}
        if self.direct:
            query = (
                "SELECT j.value, r.run_uuid, r.status FROM runs r "
                "JOIN tags p ON p.run_uuid = r.run_uuid AND p.key = 'mlflow.parentRunId' AND p.value = ? "
                "JOIN tags j ON j.run_uuid = r.run_uuid AND j.key = 'hydra_job_num' "
                "WHERE r.lifecycle_stage = 'active' AND r.experiment_id = ?"
            )
            with self._connect() as db:
                rows = tracking.retry_locked(lambda: db.execute(query, (parent_id, int(experiment_id))).fetchall())
        else:
            children = f"tags.mlflow.parentRunId = '{parent_id}'"
            runs = self._served(lambda: tracking.search_all(self.client, experiment_id, children))
            rows = [(r.data.tags.get("hydra_job_num"), r.info.run_id, r.info.status) for r in runs]
        return {int(num): (run_id, status) for num, run_id, status in rows if num in wanted}

    @staticmethod
    def _check_active(db: sqlite3.Connection, run_id: str) -> None:
        """Raise, as MLflow's store does, unless the run exists and is not deleted."""
        found = db.execute("SELECT lifecycle_stage FROM runs WHERE run_uuid = ?", (run_id,)).fetchone()
        if found is None or found[0] != "active":
            state = "missing" if found is None else found[0]
            raise ValueError(f"run {run_id}: must be active to be changed, it is {state}")


def search_finished(uri: str, experiments: list[str]) -> pd.DataFrame | None:
    """The active FINISHED runs of ``experiments`` as ``mlflow.search_runs`` gives them
    (``run_id``, ``start_time`` and ``artifact_uri``, then ``params.*``, ``metrics.*`` and
    ``tags.*``), read straight from a SQLite store of a verified schema (empty where the
    file holds no store); ``None`` for any other store (the caller uses the client)."""
    if not uri.startswith(DATABASES) or (tracking.sqlite_file(uri).is_file() and not verified(uri)):
        return None
    import numpy as np
    import pandas as pd
    import sqlalchemy

    path = sqlalchemy.engine.make_url(uri).database
    if not path or not Path(path).is_file():  # connecting would create an empty file
        return pd.DataFrame()
    runs_query = sqlalchemy.text(
        "SELECT r.run_uuid AS run_id, r.start_time, r.artifact_uri FROM runs r "
        "JOIN experiments e ON r.experiment_id = e.experiment_id "
        "WHERE e.name IN :names AND r.status = 'FINISHED' AND r.lifecycle_stage = 'active'"
    ).bindparams(sqlalchemy.bindparam("names", expanding=True))
    selected = "SELECT run_uuid AS run_id, key, value{} FROM {} WHERE run_uuid IN ({})"
    ids = runs_query.text.replace("r.run_uuid AS run_id, r.start_time, r.artifact_uri", "r.run_uuid")
    with _engine(uri).connect() as connection:
        if not sqlalchemy.inspect(connection).has_table("runs"):
            return pd.DataFrame()
        runs = pd.read_sql(runs_query, connection, params={"names": list(experiments)})
        parts = {}
        for prefix, table, extra in (
            ("params", "params", ""),
            ("metrics", "latest_metrics", ", is_nan"),
            ("tags", "tags", ""),
        ):
            query = sqlalchemy.text(selected.format(extra, table, ids)).bindparams(
                sqlalchemy.bindparam("names", expanding=True)
            )
            parts[prefix] = pd.read_sql(query, connection, params={"names": list(experiments)})
    metrics = parts["metrics"]
    metrics["value"] = np.where(metrics.pop("is_nan").astype(bool), np.nan, metrics["value"].astype(float))
    found = runs.set_index("run_id")
    for prefix, rows in parts.items():
        wide = rows.pivot(index="run_id", columns="key", values="value")
        found = found.join(wide.add_prefix(f"{prefix}."))
    return found.reset_index()


def finished_hashes(uri: str, experiment_id: str) -> dict[str, str] | None:
    """``{config hash: run id}`` of the experiment's active FINISHED runs, read with one plain
    query from a verified SQLite store (the client's search loads each run as ORM objects); ``None``
    for any other store."""
    if not verified(uri):
        return None
    query = (
        "SELECT t.value, r.run_uuid FROM runs r JOIN tags t ON t.run_uuid = r.run_uuid AND t.key = 'config_hash' "
        "WHERE r.experiment_id = ? AND r.status = 'FINISHED' AND r.lifecycle_stage = 'active'"
    )
    with contextlib.closing(sqlite3.connect(tracking.sqlite_file(uri), timeout=60)) as db:
        return dict(db.execute(query, (int(experiment_id),)).fetchall())
