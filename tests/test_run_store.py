"""The direct database writer against MLflow's own client, run for run."""

import contextlib
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import mlflow
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from mlflow.utils.uri import append_to_uri_path

from advirl import tracking
from advirl.errors import StoreUnreachableError
from advirl.run_store import RunRecord, RunStore, local_folder, search_finished


def _records(experiment_id, tmp_path):
    folder = tmp_path / "staged"  # a point's artifacts before they are written (not the store's own folder)
    (folder / "figures").mkdir(parents=True)
    (folder / "config.yaml").write_text("delta: 0.1\n")
    (folder / "figures" / "compact.png").write_bytes(b"\x89PNG not really")
    folder.chmod(0o700)  # as tempfile.mkdtemp makes a point's artifact folder
    metrics = {"return_deployed": -3.25, "gap": float("nan"), "huge": float("inf"), "tiny": -float("inf"), "n": 7}
    return [
        RunRecord(
            experiment_id,
            f"point-{i}",
            start_ms=1_700_000_000_000 + i,
            end_ms=1_700_000_000_500 + i,
            status="FINISHED" if i else "FAILED",
            tags={"config_hash": f"h{i}", "mlflow.parentRunId": "p"},
            params={"delta": str(0.1 * i), "env.name": "cliffworld"},
            metrics=metrics | {"i": i},
            artifacts=folder,
        )
        for i in range(3)
    ]


def _seen(client, experiment_id):
    """Everything a user sees of the runs, by name (run ids and artifact roots differ)."""
    found = {}
    for run in client.search_runs([experiment_id]):
        metrics = {k: ("nan" if math.isnan(v) else v) for k, v in run.data.metrics.items()}
        history = {
            k: [
                (m.value if not math.isnan(m.value) else "nan", m.step)
                for m in client.get_metric_history(run.info.run_id, k)
            ]
            for k in run.data.metrics
        }
        artifacts = sorted(
            f.path
            for top in client.list_artifacts(run.info.run_id)
            for f in ([top] if not top.is_dir else client.list_artifacts(run.info.run_id, top.path))
        )
        info = run.info
        found[info.run_name] = (
            info.status,
            info.start_time,
            info.end_time,
            info.lifecycle_stage,
            info.user_id,
            run.data.params,
            metrics,
            run.data.tags,
            history,
            artifacts,
        )
    return found


def test_direct_writes_give_the_runs_the_client_gives(tmp_path):
    seen, modes = {}, {}
    for direct in (True, False):
        uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/{direct}.db", tmp_path)
        writer = RunStore(uri)
        writer.direct = direct
        experiment_id = tracking.experiment_id(writer.client, "x", uri)
        records = _records(experiment_id, tmp_path / str(direct))
        writer.write(records)
        seen[direct] = _seen(writer.client, experiment_id)
        written = writer.client.search_runs([experiment_id])
        assert {r.run_id for r in records} == {r.info.run_id for r in written}
        root = writer.client.get_experiment(experiment_id).artifact_location
        assert all(r.info.artifact_uri == append_to_uri_path(root, r.info.run_id, "artifacts") for r in written)
        folders = [local_folder(r.info.artifact_uri) for r in written]
        modes[direct] = {oct(p.stat().st_mode) for folder in folders for p in [folder, *folder.rglob("*")]}
    assert len(seen[True]) == 3 and seen[True] == seen[False]
    assert modes[True] == modes[False]  # artifact folders and files get the permissions MLflow gives them
    # Filters and ordering on metrics read latest_metrics, which the direct path fills too.
    client = MlflowClient(tracking.resolve_uri(f"sqlite:///{tmp_path}/True.db", tmp_path))
    experiment_id = client.get_experiment_by_name("x").experiment_id
    found = client.search_runs(
        [experiment_id], "metrics.i >= 1 and attributes.status = 'FINISHED'", order_by=["metrics.i DESC"]
    )
    assert [r.info.run_name for r in found] == ["point-2", "point-1"]


WORKER = """
import sys
from pathlib import Path
from hydra import compose, initialize_config_dir
from advirl.app import CONF_DIR, run_job
from advirl.points import JobContext, PointCache
from advirl.sweep import SweepState

uri, launch_dir, experiment_id = sys.argv[1:]
with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
    cfg = compose("config", overrides=["n_demos=60", "evaluator.n_eval=20", "tracking.uri=" + uri])
ctx = JobContext(True, Path(launch_dir), SweepState("parent-id", experiment_id, uri), 0, {"attacker": "qclp"})
outcome = run_job(cfg, ctx, PointCache())
print(outcome.outcome, outcome.run_id, "mlflow" in sys.modules, "sqlalchemy" in sys.modules)
"""


def test_a_sweep_worker_writes_its_runs_to_sqlite_without_importing_mlflow(tmp_path):
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/m.db", tmp_path, create=True)
    experiment_id = tracking.experiment_id(MlflowClient(uri), "Default", uri)
    proc = subprocess.run(
        [sys.executable, "-c", WORKER, uri, str(tmp_path), experiment_id],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    outcome, run_id, mlflow_imported, sqlalchemy_imported = proc.stdout.split()
    assert (outcome, mlflow_imported, sqlalchemy_imported) == ("finished", "False", "False")
    client = MlflowClient(uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["mlflow.parentRunId"] == "parent-id"
    assert "return_deployed" in run.data.metrics and run.data.params["n_demos"] == "60"
    assert {a.path for a in client.list_artifacts(run_id)} == {"config.yaml", "figures"}
    assert {a.path for a in client.list_artifacts(run_id, "figures")} == {"figures/compact.png", "figures/point.npz"}


def test_a_failed_transaction_writes_no_run(tmp_path):
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/m.db", tmp_path)
    writer = RunStore(uri)
    experiment_id = tracking.experiment_id(writer.client, "x", uri)
    records = _records(experiment_id, tmp_path)
    records[2].run_id = records[0].run_id  # a duplicate primary key fails the whole block
    with pytest.raises(Exception, match=r"(?i)unique"):
        writer.write(records)
    assert writer.client.search_runs([experiment_id]) == []


def test_search_finished_reads_what_search_runs_reads(tmp_path):
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/m.db", tmp_path)
    writer = RunStore(uri)
    experiment_id = tracking.experiment_id(writer.client, "x", uri)
    tracking.experiment_id(writer.client, "other", uri)
    writer.write(_records(experiment_id, tmp_path))
    writer.client.delete_run(writer.client.search_runs([experiment_id], "metrics.i = 2")[0].info.run_id)
    ours = search_finished(uri, ["x", "other"]).set_index("run_id").sort_index()
    mlflow.set_tracking_uri(uri)
    theirs = mlflow.search_runs(experiment_names=["x"], filter_string="attributes.status = 'FINISHED'")
    theirs = theirs.set_index("run_id").sort_index()
    assert list(ours.index) == list(theirs.index) and len(ours) == 1  # FINISHED, not deleted
    columns = [c for c in theirs.columns if c.startswith(("params.", "metrics.", "tags."))] + ["artifact_uri"]
    assert sorted(c for c in ours.columns if c != "start_time") == sorted(columns)
    pd.testing.assert_frame_equal(ours[columns], theirs[columns], check_dtype=False)
    assert search_finished("http://127.0.0.1:1", ["x"]) is None  # a server: the caller uses the client


def test_a_point_whose_run_cannot_be_written_fails_naming_the_store(tmp_path):
    from hydra import compose, initialize_config_dir

    from advirl.app import CONF_DIR, run_job
    from advirl.points import JobContext, PointCache
    from advirl.sweep import SweepState

    bad = f"sqlite:///{tmp_path}/m.db"
    store = tracking.resolve_uri(bad, tmp_path, create=True)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["n_demos=30", "evaluator.n_eval=5", "figures=false", f"tracking.uri={bad}"])
    # A parent in an experiment the store does not hold: the writer finds no artifact root
    # for it, writes nothing, and the point fails naming the store.
    ctx = JobContext(True, tmp_path, SweepState("parent-id", "42", store), 0, {"attacker": "qclp"})
    outcome = run_job(cfg, ctx, PointCache())
    assert outcome.outcome == "failed" and outcome.run_id is None
    assert outcome.error == f"its run could not be written to {store}: experiment 42: not in the store at {store}"
    with contextlib.closing(sqlite3.connect(tracking.sqlite_file(store))) as db:
        assert db.execute("SELECT count(*) FROM runs").fetchone() == (0,)


def _store_with_experiment(tmp_path, name="x"):
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/m.db", tmp_path, create=True)
    client = MlflowClient(uri)
    return uri, client, tracking.experiment_id(client, name, uri)


def test_a_failed_write_leaves_no_artifacts_behind(tmp_path):
    uri, client, experiment_id = _store_with_experiment(tmp_path)
    records = _records(experiment_id, tmp_path)
    records[2].run_id = records[0].run_id  # the transaction fails on the duplicate key
    root = local_folder(client.get_experiment(experiment_id).artifact_location)
    with pytest.raises(Exception, match=r"(?i)unique"):
        RunStore(uri).write(records)
    assert client.search_runs([experiment_id]) == []
    assert not root.exists() or list(root.iterdir()) == []


def test_a_deleted_experiment_is_refused_as_the_client_refuses_it(tmp_path):
    uri, client, experiment_id = _store_with_experiment(tmp_path)
    client.delete_experiment(experiment_id)
    with pytest.raises(Exception, match=r"must be in the 'active' state"):  # MLflow's own refusal
        client.create_run(experiment_id)
    writer = RunStore(uri)
    assert writer.direct
    with pytest.raises(ValueError, match=r"experiment \d+ must be in the 'active' state to take runs, it is deleted"):
        writer.write(_records(experiment_id, tmp_path))
    client.restore_experiment(experiment_id)
    assert client.search_runs([experiment_id]) == []


def test_a_store_of_another_schema_is_written_through_mlflows_client(tmp_path, caplog):
    # (MLflow's client, opening such a store in a fresh process, refuses or migrates it itself.)
    from advirl import run_store

    uri, _, experiment_id = _store_with_experiment(tmp_path)
    assert run_store.schema_revision(uri) in run_store.VERIFIED_SCHEMAS
    with contextlib.closing(sqlite3.connect(tracking.sqlite_file(uri))) as db, db:
        db.execute("UPDATE alembic_version SET version_num = 'not-a-release'")
    run_store.verified.cache_clear()
    try:
        writer = RunStore(uri)
        assert not writer.direct and "schema revision not-a-release" in caplog.text
        assert search_finished(uri, ["x"]) is None  # the reader steps aside too
        through_client = []
        writer._write_through_client = through_client.append  # what MLflow then does is MLflow's call
        records = _records(experiment_id, tmp_path)
        writer.write(records)
        assert through_client == records
    finally:
        run_store.verified.cache_clear()
    assert run_store.VERIFIED_SCHEMAS[run_store.schema_revision(f"sqlite:///{_fresh_store(tmp_path)}")]


def _fresh_store(tmp_path):
    path = tmp_path / "fresh.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


def _schema(path):
    """Tables with their columns, indexes and the schema version. Not the CREATE text:
    MLflow's migrations write a table's constraints in an order that varies from run to run."""
    with contextlib.closing(sqlite3.connect(path)) as db:
        names = [n for (n,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        columns = {n: db.execute(f'PRAGMA table_info("{n}")').fetchall() for n in names}
        indexes = db.execute("SELECT name, tbl_name FROM sqlite_master WHERE type = 'index' ORDER BY name").fetchall()
        return columns, indexes, db.execute("SELECT version_num FROM alembic_version").fetchall()


def test_a_seeded_store_is_the_one_mlflow_creates(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MLflow names the Default experiment's artifacts from the cwd
    own = tmp_path / "own.db"
    MlflowClient(f"sqlite:///{own}").search_experiments()
    seeded = Path(tracking.resolve_uri("sqlite:///seeded.db", tmp_path, create=True)[len(tracking.SQLITE) :])
    assert seeded.exists() and _schema(seeded) == _schema(own)
    assert not Path(tracking.resolve_uri("sqlite:///read.db", tmp_path)[len(tracking.SQLITE) :]).exists()
    experiments = [
        [(e.experiment_id, e.name, e.artifact_location) for e in MlflowClient(f"sqlite:///{db}").search_experiments()]
        for db in (own, seeded)
    ]
    assert experiments[0] == experiments[1] and experiments[0][0][1] == "Default"


def test_seeding_never_replaces_a_store(tmp_path):
    uri = tracking.resolve_uri("sqlite:///m.db", tmp_path, create=True)
    client = MlflowClient(uri)
    experiment = tracking.experiment_id(client, "kept", uri)
    tracking._seed(tmp_path / "m.db")
    assert MlflowClient(uri).get_experiment(experiment).name == "kept"
    assert [p.name for p in tmp_path.iterdir()] == ["m.db"]  # no scratch copy left behind


def test_finished_hashes_are_those_the_client_finds(tmp_path):
    from advirl.run_store import finished_hashes

    uri, client, experiment_id = _store_with_experiment(tmp_path)
    RunStore(uri).write(_records(experiment_id, tmp_path))  # point-0 FAILED, the others FINISHED
    client.delete_run(client.search_runs([experiment_id], "tags.config_hash = 'h2'")[0].info.run_id)
    assert finished_hashes(uri, experiment_id) == tracking.finished_runs(client, experiment_id)
    assert set(finished_hashes(uri, experiment_id)) == {"h1"}
    assert finished_hashes("http://127.0.0.1:1", experiment_id) is None


def _sweep_by_both_paths(tmp_path, direct):
    """A sweep's parent as the launcher keeps it, on a fresh store, by one path: the experiment
    created, a sweep refused after a stale one is closed, tags, counts twice, an artifact, the end."""
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/{direct}/m.db", tmp_path, create=True)
    store = RunStore(uri)
    store.direct = direct
    experiment_id = store.experiment_id("sweeps/one")
    assert store.experiment_id("sweeps/one") == experiment_id  # got, not made again
    stale = store.start_run(experiment_id, "sweep stale", {"advirl.sweep": "true", "n": "1"})
    ours = store.start_run(experiment_id, "sweep ours", {"advirl.sweep": "true", "n": "2"})
    store.start_run(experiment_id, "not a sweep", {"n": "3"})
    running = {run.run_id: run for run in store.running_sweeps(experiment_id)}
    assert set(running) == {stale.run_id, ours.run_id}
    assert running[ours.run_id].tags == {"advirl.sweep": "true", "n": "2", "mlflow.runName": "sweep ours"}
    assert running[ours.run_id].start_time == ours.start_time
    store.close_failed(stale.run_id, "its launcher stopped")
    assert [run.run_id for run in store.running_sweeps(experiment_id)] == [ours.run_id]
    store.set_tags(ours.run_id, {"advirl.heartbeat": "1"})
    store.set_tags(ours.run_id, {"advirl.heartbeat": "2"})  # replaced, not added
    store.log(ours.run_id, metrics={"n_jobs": 8, "n_lost": float("nan")}, tags={"cancelled": "SIGINT"})
    store.log(ours.run_id, metrics={"n_jobs": 9})  # a later value is the latest
    report = tmp_path / f"report-{direct}"
    report.mkdir()
    (report / "claims.md").write_text("# claims\n")
    store.log_artifacts(ours.run_id, report, "report")
    store.end_run(ours.run_id, "FINISHED")
    client = MlflowClient(uri)
    runs = {r.info.run_name: r for r in client.search_runs([experiment_id])}
    experiment = client.get_experiment(experiment_id)
    seen = {
        "experiment": (experiment.name, experiment.lifecycle_stage, experiment.tags),
        "folder": str(local_folder(experiment.artifact_location).relative_to(tmp_path / str(direct))),
        "statuses": {name: run.info.status for name, run in runs.items()},
        "stale": runs["sweep stale"].data.tags.get("error"),
        "ours": (runs["sweep ours"].data.tags, runs["sweep ours"].data.metrics["n_jobs"]),
        "nan": math.isnan(runs["sweep ours"].data.metrics["n_lost"]),
        "history": [m.value for m in client.get_metric_history(ours.run_id, "n_jobs")],
        "artifacts": [f.path for f in client.list_artifacts(ours.run_id, "report")],
        "ended": runs["sweep ours"].info.end_time >= ours.start_time,
    }
    return seen


def test_a_sweeps_parent_kept_directly_is_the_one_the_client_keeps(tmp_path):
    direct, client = (_sweep_by_both_paths(tmp_path, d) for d in (True, False))
    assert direct == client
    assert direct["statuses"] == {"sweep stale": "FAILED", "sweep ours": "FINISHED", "not a sweep": "RUNNING"}
    assert direct["history"] == [8.0, 9.0] and direct["ours"][1] == 9.0 and direct["nan"]
    assert direct["folder"] == "artifacts/sweeps%2Fone"  # a name, not a path


def test_a_run_that_is_not_active_is_not_changed(tmp_path):
    uri, client, experiment_id = _store_with_experiment(tmp_path)
    store = RunStore(uri)
    run = store.start_run(experiment_id, "sweep", {"advirl.sweep": "true"})
    client.delete_run(run.run_id)
    with pytest.raises(ValueError, match=f"run {run.run_id}: must be active to be changed, it is deleted"):
        store.end_run(run.run_id, "FINISHED")
    with pytest.raises(ValueError, match="it is missing"):
        store.set_tags("0" * 32, {"a": "b"})


def test_a_store_that_does_not_answer_is_retried_until_the_outage_allows_then_given_up(capsys, monkeypatch):
    monkeypatch.setattr(tracking.time, "sleep", lambda s: None)
    clock = iter(range(0, 1000, 3))  # each look at the clock 3 s later
    monkeypatch.setattr(tracking.time, "monotonic", lambda: next(clock))
    calls = []

    def refused():
        calls.append(1)
        raise RuntimeError("API request failed") from ConnectionRefusedError(111, "Connection refused")

    with pytest.raises(StoreUnreachableError, match=r"did not answer for \d+ s \(tracking.outage=10\)"):
        tracking.retry_unreachable(refused, "http://127.0.0.1:1", outage=10)
    assert 2 <= len(calls) <= 4  # tried again, then given up within the outage
    assert capsys.readouterr().err.count("does not answer") == 1  # said once, not at every try

    answers = iter([ConnectionResetError(104, "reset"), "run"])

    def flaky():
        step = next(answers)
        if isinstance(step, BaseException):
            raise step
        return step

    assert tracking.retry_unreachable(flaky, "http://127.0.0.1:1", outage=10) == "run"
    assert "answers again" in capsys.readouterr().err

    def wrong():  # not an outage: raised at once, never retried
        calls.append(1)
        raise ValueError("INVALID_PARAMETER_VALUE")

    calls.clear()
    with pytest.raises(ValueError):
        tracking.retry_unreachable(wrong, "http://127.0.0.1:1", outage=10)
    assert len(calls) == 1
