"""MLflow helpers: store location, experiments, parent/child runs, batch logging, resume.

Layout: every experiment point is one run. A Hydra multirun is one parent run, opened
by :class:`advirl.callbacks.ParentRun` at multirun start; each job is a child linked by
``parent_run_id`` (``nested=True`` does not cross the joblib worker processes). The
default store is SQLite at ``mlruns/mlflow.db`` with artifacts under ``mlruns/``, both
relative to the launch directory.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import subprocess
import time
from functools import lru_cache
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from mlflow.entities import Metric, Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from advirl.errors import ConfigError

SQLITE = "sqlite:///"
#: Config keys that do not change a point's numbers, left out of its hash.
UNHASHED_KEYS = ("tracking", "cache", "figures")
T = TypeVar("T")


def resolve_uri(uri: str, launch_dir: Path) -> str:
    """Make a relative SQLite path absolute against the launch directory (and create its folder)."""
    if uri.startswith(SQLITE):
        path = Path(uri[len(SQLITE):])
        path = path if path.is_absolute() else launch_dir / path
        path.parent.mkdir(parents=True, exist_ok=True)
        return SQLITE + str(path)
    if "://" not in uri:
        raise ConfigError(
            f"tracking.uri={uri!r}: MLflow no longer accepts a plain file store; "
            "use sqlite:///mlruns/mlflow.db or an http(s) server address"
        )
    return uri


def artifact_location(uri: str, experiment: str) -> str | None:
    """Artifacts of a SQLite store live beside the database; a server chooses its own."""
    if uri.startswith(SQLITE):
        return (Path(uri[len(SQLITE):]).parent / experiment).as_uri()
    return None


def check_reachable(uri: str, timeout: float) -> None:
    """Fail fast, before any compute, when a tracking server does not answer."""
    if not uri.startswith(("http://", "https://")):
        return
    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout).close()
    except (urllib.error.URLError, OSError) as err:
        reason = getattr(err, "reason", err)
        raise ConfigError(
            f"tracking.uri={uri} is unreachable ({reason}); start the MLflow server "
            "or use tracking.uri=sqlite:///mlruns/mlflow.db"
        ) from None


def retry_locked(fn: Callable[[], T], attempts: int = 8) -> T:
    """Run ``fn``, retrying with backoff while SQLite reports the database as locked."""
    for attempt in range(attempts):
        try:
            return fn()
        except (MlflowException, sqlite3.OperationalError) as err:
            if "locked" not in str(err) or attempt == attempts - 1:
                raise
            time.sleep(0.05 * 2**attempt)
    raise AssertionError("unreachable")


def experiment_id(client: MlflowClient, name: str, uri: str) -> str:
    """Get or create the experiment; safe when two processes race to create it."""
    found = client.get_experiment_by_name(name)
    if found is not None:
        return found.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_location(uri, name))
    except MlflowException:
        found = client.get_experiment_by_name(name)
        if found is None:
            raise
        return found.experiment_id


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"env": {"horizon": 10}}`` → ``{"env.horizon": "10"}``."""
    flat: dict[str, str] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat |= flatten(value, name + ".")
        else:
            flat[name] = json.dumps(value) if isinstance(value, (list, dict)) else str(value)
    return flat


def config_hash(config: Mapping[str, Any]) -> str:
    """SHA-256 of the resolved config without the keys that do not change results."""
    kept = {k: v for k, v in config.items() if k not in UNHASHED_KEYS}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()[:16]


@lru_cache(maxsize=8)
def git_commit(cwd: Path) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def finished_runs(client: MlflowClient, experiment: str) -> dict[str, str]:
    """``{config hash: run id}`` of every FINISHED run in the experiment."""
    found: dict[str, str] = {}
    token = None
    while True:
        page = retry_locked(lambda: client.search_runs(
            [experiment], filter_string="attributes.status = 'FINISHED'", max_results=5000, page_token=token))
        found |= {r.data.tags["config_hash"]: r.info.run_id for r in page if "config_hash" in r.data.tags}
        token = page.token
        if not token:
            return found


def log_batch(client: MlflowClient, run_id: str, metrics: Mapping[str, float] = {},
              params: Mapping[str, str] = {}, tags: Mapping[str, str] = {}) -> None:
    """One batched write of metrics, params and tags."""
    now = int(time.time() * 1000)
    retry_locked(lambda: client.log_batch(
        run_id,
        metrics=[Metric(k, float(v), now, 0) for k, v in metrics.items()],
        params=[Param(k, v) for k, v in params.items()],
        tags=[RunTag(k, str(v)) for k, v in tags.items()],
    ))
