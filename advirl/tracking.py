"""MLflow helpers: store location, experiments, parent/child runs, batch logging, resume.

Layout: every experiment point is one run. A Hydra multirun is one parent run, opened
by :class:`advirl.callbacks.ParentRun` at multirun start; each job is a child linked by
``parent_run_id`` (``nested=True`` does not cross the joblib worker processes). The
default store is SQLite at ``mlruns/mlflow.db`` with artifacts under ``mlruns/artifacts/``,
both relative to the launch directory (``output_dir``, where the cache and each run's and
sweep's folder go too).

MLflow is imported inside the functions that talk to the store, so that a config can be
composed and validated, and rejected, without paying for that import.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import sqlite3
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from advirl.errors import ConfigError, StoreUnreachableError, one_line
from advirl.folders import user_cache

if TYPE_CHECKING:
    from mlflow.tracking import MlflowClient

SQLITE = "sqlite:///"
#: Config keys that do not change a point's numbers, left out of its hash.
UNHASHED_KEYS = ("tracking", "cache", "figures", "verbose", "output_dir")
T = TypeVar("T")


def quiet_mlflow() -> None:
    """Before ``import mlflow``: no usage telemetry and no "View run" line per run, unless
    the user set them (``MLFLOW_DISABLE_TELEMETRY``, ``MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT``).

    A sweep's progress display and a single run's summary already say where the runs are.
    And MLflow 3 fetches its telemetry settings in a thread: where that fails (a node
    without internet) the thread deletes an environment variable while a request in
    another thread iterates ``os.environ`` for proxies, and the request fails with
    KeyError '_MLFLOW_TELEMETRY_SESSION_ID': points of a SLURM sweep writing to a server
    failed so.
    """
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
    for key, value in CLIENT_SETTINGS.items():
        os.environ.setdefault(key, value)


#: MLflow's client, for a tracking server: a request that goes unanswered fails within
#: seconds instead of retrying for minutes, and :func:`retry_unreachable` decides how long to
#: go on (``tracking.outage``), saying so.
CLIENT_SETTINGS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "20"}
#: Seconds between two tries of an unreachable store, at most (the first waits 1 s, then doubling).
BACKOFF_MAX_S = 10.0


def resolve_uri(uri: str, launch_dir: Path, *, create: bool = False) -> str:
    """Make a relative SQLite path absolute against the launch directory and create its
    folder; with ``create`` (a caller about to write runs), seed a missing database from
    :func:`empty_store`."""
    if uri.startswith(SQLITE):
        path = Path(uri[len(SQLITE) :])
        path = path if path.is_absolute() else launch_dir / path
        path.parent.mkdir(parents=True, exist_ok=True)
        if create and not path.exists():
            _seed(path)
        return SQLITE + str(path)
    if "://" not in uri or (uri.startswith("file:") and os.environ.get("MLFLOW_ALLOW_FILE_STORE") != "true"):
        raise ConfigError(
            f"tracking.uri={uri!r}: MLflow no longer accepts a plain file store; "
            "use sqlite:///mlruns/mlflow.db or an http(s) server address"
        )
    if uri.startswith("sqlite:"):  # sqlite:// alone is an in-memory database, gone with its connection
        raise ConfigError(f"tracking.uri={uri!r}: a SQLite store needs a file, e.g. sqlite:///mlruns/mlflow.db")
    return uri


def empty_store() -> Path:
    """An SQLite database that MLflow has created and migrated, less its Default
    experiment (whose artifact root names the folder it was made in; MLflow adds it back
    on first open). Made once per MLflow version in the user's cache folder: migrating a
    new database takes MLflow over a second, copying this one milliseconds."""
    from importlib.metadata import version

    cache = user_cache()
    template = cache / f"mlflow-{version('mlflow')}-empty.db"
    if not template.exists():
        from mlflow.tracking import MlflowClient

        cache.mkdir(parents=True, exist_ok=True)
        scratch = cache / f".{uuid.uuid4().hex}.db"
        MlflowClient(SQLITE + str(scratch)).search_experiments()
        with contextlib.closing(sqlite3.connect(scratch)) as db, db:
            db.execute("DELETE FROM experiments")
        os.replace(scratch, template)  # atomic: a racing process finds a whole file or none
    return template


def _seed(path: Path) -> None:
    """Copy :func:`empty_store` to ``path`` unless a racing process created it first."""
    scratch = path.with_name(f".{uuid.uuid4().hex}.db")
    shutil.copyfile(empty_store(), scratch)
    # A link fails where path exists, so a store in use is never replaced; where the
    # file system has no hard links it fails too, and MLflow creates the store itself.
    with contextlib.suppress(OSError):
        os.link(scratch, path)
    scratch.unlink()


def sqlite_file(uri: str) -> Path:
    """The database file of a ``sqlite:///`` URI (relative, or absolute with four slashes)."""
    return Path(uri[len(SQLITE) :].split("?", 1)[0])


def artifact_location(uri: str, experiment: str) -> str | None:
    """Artifacts of a SQLite store live beside the database, in ``artifacts/``, one folder an
    experiment; a server chooses its own. The folder's name is the experiment's name
    percent-encoded (:func:`experiment_folder`), so that no name reaches outside that
    folder. (An experiment keeps the location it was made with.)"""
    if uri.startswith(SQLITE):
        root = sqlite_file(uri).parent.resolve() / "artifacts"
        folder = root / experiment_folder(experiment)
        assert folder.parent == root, folder  # experiment_folder leaves no separator or '..'
        return folder.as_uri()
    return None


def experiment_folder(experiment: str) -> str:
    """A folder name for an experiment name: every character but letters, digits and ``_-.``
    percent-encoded (``/`` as ``%2F``), and a leading dot too, so that ``..`` or ``.hidden``
    stays a plain name inside the store's folder.

    Raises:
        ConfigError: an empty name.
    """
    if not experiment:
        raise ConfigError("tracking.experiment: the experiment needs a name")
    folder = urllib.parse.quote(experiment, safe="")
    return "%2E" + folder[1:] if folder.startswith(".") else folder


def answers(uri: str, timeout: float = 2.0) -> bool:
    """Whether a tracking server answers its health check (a database file always does)."""
    if not uri.startswith(("http://", "https://")):
        return True
    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout).close()
    except (urllib.error.URLError, OSError):
        return False
    return True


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


#: Retries made in this process, by cause (``scripts/tracking_load.py`` reports them).
RETRIES: Counter[str] = Counter()


def retry_locked(fn: Callable[[], T], attempts: int = 8) -> T:
    """Run ``fn``, retrying with backoff while SQLite reports the database as locked."""
    # MLflow raises its own exception only where it is imported; a sweep worker writing
    # to SQLite directly never imports it.
    mlflow_errors = sys.modules.get("mlflow.exceptions")
    errors = (sqlite3.OperationalError, *([mlflow_errors.MlflowException] if mlflow_errors else []))
    for attempt in range(attempts):
        try:
            return fn()
        except errors as err:
            if "locked" not in str(err) or attempt == attempts - 1:
                raise
            RETRIES["locked"] += 1
            time.sleep(0.05 * 2**attempt)
    raise AssertionError("unreachable")


def unreachable(err: BaseException) -> bool:
    """Whether an error says the store did not answer: a connection refused, reset or timed
    out, or a server that kept answering 5xx, anywhere in the chain of causes (MLflow wraps
    the request's error in its own)."""
    if isinstance(err, StoreUnreachableError):  # a retry that has given up already
        return False
    requests = sys.modules.get("requests")  # MLflow's HTTP client, once MLflow is imported
    kinds: tuple[type[BaseException], ...] = (ConnectionError, TimeoutError)
    if requests is not None:
        kinds += (requests.exceptions.ConnectionError, requests.exceptions.Timeout, requests.exceptions.RetryError)
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, kinds):
            return True
        cause = cause.__cause__ or cause.__context__
    return False


def retry_unreachable(fn: Callable[[], T], uri: str, outage: float) -> T:
    """Run ``fn``; while the store at ``uri`` does not answer (:func:`unreachable`), try again,
    waiting 1 s, then twice as long each time up to :data:`BACKOFF_MAX_S`, for up to ``outage``
    seconds from the first failure. Says so in one line on stderr at the first failure and
    once the store answers again.

    Raises:
        StoreUnreachableError: the store did not answer within ``outage`` seconds.
    """
    first: float | None = None
    wait = 1.0
    while True:
        try:
            result = fn()
        except Exception as err:
            if not unreachable(err):
                raise
            if outage <= 0:  # one try: the caller says what it makes of a failure
                raise StoreUnreachableError(f"the tracking store at {uri} does not answer: {one_line(err)}") from err
            now = time.monotonic()
            if first is None:
                first = now
                print(
                    f"advirl: the tracking store at {uri} does not answer ({one_line(err)}); "
                    f"retrying for up to {outage:g} s (tracking.outage)",
                    file=sys.stderr,
                    flush=True,
                )
            if now - first + wait > outage:
                raise StoreUnreachableError(
                    f"the tracking store at {uri} did not answer for {now - first:.0f} s "
                    f"(tracking.outage={outage:g}): {one_line(err)}"
                ) from err
            time.sleep(wait)
            wait = min(2 * wait, BACKOFF_MAX_S)
            continue
        if first is not None:
            print(f"advirl: the tracking store at {uri} answers again", file=sys.stderr, flush=True)
        return result


#: The experiment tag by which MLflow's UI (3.x) opens an experiment on its training runs
#: instead of its GenAI overview.
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}
#: The runs table's columns a user compares, as MLflow's UI keys them.
COMPARED_COLUMNS = (
    "params.`delta`",
    "params.`epsilon`",
    "tags.`attacker`",
    "tags.`learner`",
    "tags.`defence`",
    "metrics.`return_deployed`",
    "metrics.`return_relearned`",
    "params.`seed`",
)
#: The name of the runs table's view with those columns, which every experiment holds as the
#: tag ``mlflow.sharedViewState.<name>``: MLflow's UI opens it for the URL
#: ``#/experiments/<id>/runs?viewStateShareKey=<name>`` (:func:`runs_page`; checked on 3.18).
VIEW = "advirl"
#: The tags of every experiment advirl makes (each one an older experiment lacks is added).
EXPERIMENT_TAGS = EXPERIMENT_KIND | {
    f"mlflow.sharedViewState.{VIEW}": json.dumps({"selectedColumns": list(COMPARED_COLUMNS)})
}


def view_hint(uri: str, given: str, experiment_id: str) -> str:
    """How to see an experiment's runs table: a tracking server's page, or the ``mlflow ui``
    command for a database (as the user gave its URI, ``given``) and the page it serves."""
    if uri.startswith(("http://", "https://")):
        return f"open {runs_page(uri, experiment_id)}"
    database = given if uri.startswith(SQLITE) else uri
    page = runs_page("http://127.0.0.1:5000", experiment_id)
    return f"mlflow ui --backend-store-uri {database} --host 127.0.0.1, then open {page}"


def runs_page(server: str, experiment_id: str) -> str:
    """The URL of an experiment's runs table at ``server`` (an MLflow UI or tracking server),
    with the compared columns shown (:data:`VIEW`)."""
    return f"{server.rstrip('/')}/#/experiments/{experiment_id}/runs?viewStateShareKey={VIEW}"


def experiment_id(client: MlflowClient, name: str, uri: str) -> str:
    """Get or create the experiment, tagged :data:`EXPERIMENT_TAGS` (an experiment made before
    advirl tagged them gets each tag it lacks: a kind of its own stays); safe when two
    processes race to create it."""
    from mlflow.exceptions import MlflowException

    found = client.get_experiment_by_name(name)
    if found is None:
        try:
            return client.create_experiment(name, artifact_location=artifact_location(uri, name), tags=EXPERIMENT_TAGS)
        except MlflowException:
            found = client.get_experiment_by_name(name)
            if found is None:
                raise
    for key, value in EXPERIMENT_TAGS.items():
        if key not in found.tags:
            retry_locked(functools.partial(client.set_experiment_tag, found.experiment_id, key, value))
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


def config_hash(config: Mapping[str, Any], world: str, code: str) -> str:
    """What determines a point's numbers, hashed: the resolved config without the keys
    that do not change results, the world's content (``world``, e.g.
    :meth:`~advirl.mdp.TabularMDP.fingerprint`, so that a map file edited in place counts)
    and the code (``code``, :func:`advirl.provenance.code_fingerprint`)."""
    kept = {k: v for k, v in config.items() if k not in UNHASHED_KEYS}
    payload = json.dumps({"config": kept, "world": world, "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def search_all(client: MlflowClient, experiment: str, filter_string: str = "") -> list[Any]:
    """Every run of the experiment that ``filter_string`` matches, page by page."""
    runs: list[Any] = []
    token: str | None = None
    while True:
        search = functools.partial(
            client.search_runs, [experiment], filter_string=filter_string, max_results=5000, page_token=token
        )
        page = retry_locked(search)
        runs += page
        token = page.token
        if not token:
            return runs


def finished_runs(client: MlflowClient, experiment: str) -> dict[str, str]:
    """``{config hash: run id}`` of every FINISHED run in the experiment."""
    runs = search_all(client, experiment, "attributes.status = 'FINISHED'")
    return {r.data.tags["config_hash"]: r.info.run_id for r in runs if "config_hash" in r.data.tags}


def log_batch(
    client: MlflowClient,
    run_id: str,
    metrics: Mapping[str, float] | None = None,
    params: Mapping[str, str] | None = None,
    tags: Mapping[str, str] | None = None,
) -> None:
    """One batched write of metrics, params and tags."""
    from mlflow.entities import Metric, Param, RunTag

    now = int(time.time() * 1000)
    retry_locked(
        lambda: client.log_batch(
            run_id,
            metrics=[Metric(k, float(v), now, 0) for k, v in (metrics or {}).items()],
            params=[Param(k, v) for k, v in (params or {}).items()],
            tags=[RunTag(k, str(v)) for k, v in (tags or {}).items()],
        )
    )
