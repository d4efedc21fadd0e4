"""Runs on a SQLite store, read and written without MLflow's ORM: a block's runs in one
transaction, a sweep's runs in four queries.

A point's run is written once, complete, after the point is computed. Through the
client, one run costs a create, a batch of params, metrics and tags, and a terminate:
four transactions of SQLAlchemy ORM work, ~45 ms on SQLite. On a SQLite store (a
``sqlite:`` tracking URI) :class:`RunWriter` instead inserts a whole
block of runs in one transaction of plain INSERTs into MLflow's own tables (created and
migrated by MLflow itself), rows exactly as the client writes them: the run, its tags
with ``mlflow.runName``, its params, and each metric in both ``metrics`` and
``latest_metrics``; and it copies a run's artifacts into a local artifact root itself.
That path imports neither MLflow nor SQLAlchemy (~2.3 s of imports in every sweep
worker). Any other store (a tracking server, ``http[s]:``, or a database this is not
tested on) gets the client's calls, one run at a time, as does an artifact root that is
not a local folder.

Reading a sweep's runs back through ``mlflow.search_runs`` loads every run as ORM objects
(~3 ms a run, most of an end-of-sweep report); :func:`search_finished` reads the same
columns with four plain queries. ``tests/test_run_store.py`` checks both against MLflow's
own client.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import shutil
import sqlite3
import time
import urllib.parse
import urllib.request
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from advirl import tracking

if TYPE_CHECKING:
    import pandas as pd
    from mlflow.tracking import MlflowClient
    from sqlalchemy.engine import Engine

#: MLflow stores a NaN metric as 0 with ``is_nan``, and ±inf as the largest float.
LARGEST = 1.7976931348623157e308
#: Tracking URIs whose database the writer inserts into directly (the tested ones).
DATABASES = ("sqlite:",)


@dataclass
class RunRecord:
    """One finished (or failed) point's run, ready to be written."""

    experiment_id: str
    name: str
    start_ms: int
    end_ms: int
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


class RunWriter:
    """Writes :class:`RunRecord` s to the store at ``uri`` (module docstring)."""

    def __init__(self, uri: str):
        self.uri = uri
        self.direct = uri.startswith(DATABASES)

    @functools.cached_property
    def client(self) -> MlflowClient:
        from mlflow.tracking import MlflowClient

        return MlflowClient(self.uri)

    def _connect(self) -> sqlite3.Connection:
        # Wait up to a minute for another worker's transaction; retry_locked then retries.
        return sqlite3.connect(tracking.sqlite_file(self.uri), timeout=60)

    @functools.cache  # noqa: B019 (one writer per store and process)
    def _artifact_root(self, experiment_id: str) -> str:
        if not self.direct:
            return self.client.get_experiment(experiment_id).artifact_location
        query = "SELECT artifact_location FROM experiments WHERE experiment_id = ?"
        with contextlib.closing(self._connect()) as db:
            found = db.execute(query, (int(experiment_id),)).fetchone()
        if found is None:
            raise ValueError(f"experiment {experiment_id}: not in the store at {self.uri}")
        return found[0]

    def artifact_uri(self, record: RunRecord) -> str:
        """``<experiment's artifact root>/<run id>/artifacts``, as MLflow's ``create_run`` makes it."""
        root = self._artifact_root(record.experiment_id)
        if local_folder(root) is not None:
            return f"{root.rstrip('/')}/{record.run_id}/artifacts"
        from mlflow.utils.uri import append_to_uri_path

        return append_to_uri_path(root, record.run_id, "artifacts")

    def write(self, records: list[RunRecord]) -> None:
        """Write every record: on SQLite, artifacts first, then all runs in one
        transaction; else run by run through the client (which assigns the run ids)."""
        if not records:
            return
        if not self.direct:
            for record in records:
                self._write_through_client(record)
            return
        for record in records:
            if record.artifacts is not None:
                self._copy_artifacts(record)
        rows = self._rows(records)
        tracking.retry_locked(functools.partial(self._insert, rows))

    def _copy_artifacts(self, record: RunRecord) -> None:
        assert record.artifacts is not None
        artifact_uri = self.artifact_uri(record)
        folder = local_folder(artifact_uri)
        if folder is None:
            tracking.upload_artifacts(artifact_uri, record.artifacts, self.uri)
            return
        # As MLflow's local artifact repository copies: folders made afresh (with the
        # umask's permissions, not those of the temporary folder), files with their own.
        for parent, _, files in os.walk(record.artifacts):
            into = folder / Path(parent).relative_to(record.artifacts)
            into.mkdir(parents=True, exist_ok=True)
            for name in files:
                shutil.copy2(Path(parent, name), into / name)

    def _insert(self, rows: dict[str, list[dict[str, Any]]]) -> None:
        with contextlib.closing(self._connect()) as db, db:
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
                    run_uuid=r.run_id, name=r.name, source_type="UNKNOWN", source_name="", entry_point_name="",
                    user_id="unknown", status=r.status, start_time=r.start_ms, end_time=r.end_ms,
                    deleted_time=None, source_version="", lifecycle_stage="active",
                    artifact_uri=self.artifact_uri(r), experiment_id=int(r.experiment_id),
                )
            )  # fmt: skip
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
        client = self.client
        run = tracking.retry_locked(
            lambda: client.create_run(
                record.experiment_id, start_time=record.start_ms, tags=record.tags, run_name=record.name
            )
        )
        record.run_id = run.info.run_id
        tracking.log_batch(client, record.run_id, params=record.params, metrics=record.metrics)
        if record.artifacts is not None:
            tracking.upload_artifacts(run.info.artifact_uri, record.artifacts, self.uri)
        tracking.retry_locked(
            lambda: client.set_terminated(record.run_id, status=record.status, end_time=record.end_ms)
        )


def search_finished(uri: str, experiments: list[str]) -> pd.DataFrame | None:
    """The active FINISHED runs of ``experiments`` as ``mlflow.search_runs`` gives them
    (``run_id``, ``start_time`` and ``artifact_uri``, then ``params.*``, ``metrics.*`` and
    ``tags.*``), read straight from a SQLite store (empty where the file holds no store);
    ``None`` for any other store."""
    if not uri.startswith(DATABASES):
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
        for prefix, table, extra in (("params", "params", ""), ("metrics", "latest_metrics", ", is_nan"),
                                     ("tags", "tags", "")):  # fmt: skip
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
