"""Hydra callbacks: the MLflow parent run of a multirun, and the sweeper's errors said in one line.

The parent run and the experiment are kept through :class:`advirl.run_store.RunStore`: on a
SQLite store straight in its tables, so that the launching process imports neither MLflow
nor SQLAlchemy unless it draws the sweep's report.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import sys
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from advirl import tracking
from advirl.errors import ConfigError, StoreUnreachableError, one_line
from advirl.provenance import code_version
from advirl.run_store import RunStore, StoredRun
from advirl.sweep import (
    HOST,
    PID,
    Heartbeat,
    SweepDir,
    SweepState,
    count_metrics,
    launcher_alive,
    launcher_tags,
    sweep_name,
)
from advirl.sweep import exit_status as sweep_exit_status
from advirl.targets import check_config_code
from advirl.workers import start_workers, stop_workers

log = logging.getLogger(__name__)

#: The exit status of the last sweep this process ran (``advirl.__main__`` exits with it).
exit_status = 0
#: The running sweeps' heartbeats, by parent run id.
_HEARTBEATS: dict[str, Heartbeat] = {}


class ParentRun(Callback):
    """Opens one parent run at multirun start and closes it with the job counts at the end.

    The experiment is created here, once, so the workers never race to create it on
    SQLite. A live sweep already running in the experiment refuses this one (two sweeps
    would run the points they share; :mod:`advirl.sweep`), and a parent whose launcher is
    gone is closed FAILED. The parent's id and the FINISHED config hashes
    (:class:`SweepState`) go to the sweep dir's mirror, where the launcher picks them up
    and hands them to its tasks. At the end the parent gets the count of each outcome the
    launcher recorded (the numbers its summary printed), and is FAILED if any point
    failed or was lost, or the sweep was cancelled.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        # Hydra turns a callback's exception into a warning and launches the sweep anyway,
        # every point then failing on the same cause: a sweep that cannot start stops here.
        try:
            self._start(config)
        except BaseException as err:  # a refused sweep exits here too: its workers go first
            stop_workers()
            if not isinstance(err, Exception):
                raise
            print(f"advirl: error: the sweep cannot start: {err}", file=sys.stderr)
            raise SystemExit(1) from err

    def _start(self, config: DictConfig) -> None:
        check_config_code(config)  # before the sweeper and its launcher are built from it
        start_workers(config)  # their imports overlap the parent run's creation
        launch_dir = Path(config.hydra.runtime.cwd)
        uri = tracking.resolve_uri(config.tracking.uri, launch_dir, create=True)
        tracking.check_reachable(uri, config.tracking.timeout)
        store = RunStore(uri, config.tracking.outage)
        name = config.tracking.experiment
        experiment = store.experiment_id(name)
        refuse_if_running(store, experiment, name)
        sweep_dir = launch_dir / config.hydra.sweep.dir
        overrides = " ".join(config.hydra.overrides.task)
        tags = {
            "advirl.sweep": "true",
            "sweep_dir": str(sweep_dir),
            "overrides": overrides,
            "code_version": code_version(),
        } | launcher_tags()
        run = store.start_run(experiment, sweep_name(config.hydra.overrides.task, sweep_dir.name), tags)
        # Two sweeps started at the same moment both pass the check above: the later one yields.
        refuse_if_running(store, experiment, name, started_after=run)
        finished = store.finished(experiment) if config.tracking.skip_finished else {}
        state = SweepState(run.run_id, experiment, uri, finished)
        SweepDir(sweep_dir).write_parent(state)
        # Until the sweep ends, its report included. Kept out of the callback, which Hydra's
        # joblib launcher pickles for its workers.
        _HEARTBEATS[state.run_id] = Heartbeat(state, config.tracking.outage).start()
        log.info("MLflow parent run %s in experiment '%s'", run.run_id, name)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        global exit_status
        launch_dir = Path(config.hydra.runtime.cwd)
        sweep = SweepDir(launch_dir / config.hydra.sweep.dir)
        parent = sweep.parent()
        if parent is None:
            return
        if (heartbeat := _HEARTBEATS.pop(parent.run_id, None)) is not None:
            heartbeat.stop()  # the status below says whether the sweep is done
        counts = sweep.outcomes()
        cancelled = sweep.cancelled()
        exit_status = sweep_exit_status(counts, cancelled)
        store = RunStore(parent.uri, config.tracking.outage)
        metrics = count_metrics(counts)
        tags = {"cancelled": signal.Signals(cancelled).name} if cancelled is not None else {}
        try:
            store.log(parent.run_id, metrics=metrics, tags=tags)
            done = counts.get("finished", 0) + counts.get("skipped", 0)
            if config.tracking.report and done and cancelled is None:
                self._report(store, parent, config, sweep)
            store.end_run(parent.run_id, "FAILED" if exit_status else "FINISHED")
        except StoreUnreachableError as err:  # the points' outcomes stay in the sweep dir
            print(
                f"advirl: error: the sweep's parent run {parent.run_id} could not be closed with its counts ({err}); "
                f"they are in {sweep.root}, and the next sweep into experiment '{config.tracking.experiment}' "
                "writes them to it",
                file=sys.stderr,
            )
            exit_status = exit_status or 1  # lost points say 4; else the store itself failed
        log.info("sweep done: %s", ", ".join(f"{v} {k}" for k, v in metrics.items()))
        log.info("view: %s", tracking.view_hint(parent.uri, config.tracking.uri, parent.experiment_id))

    @staticmethod
    def fail(config: DictConfig, message: str) -> None:
        """Close the sweep's parent run FAILED with ``message`` (a launcher that could not
        run its tasks); nothing if the sweep has no parent yet."""
        parent = SweepDir(Path(config.hydra.runtime.cwd) / config.hydra.sweep.dir).parent()
        if parent is not None:
            RunStore(parent.uri, config.tracking.outage).close_failed(parent.run_id, message)

    @staticmethod
    def _report(store: RunStore, parent: SweepState, config: DictConfig, sweep: SweepDir) -> None:
        """Sweep figures and claims, logged to the parent run: of the sweep's own points (those
        it skipped as FINISHED included), or with ``tracking.report_runs=experiment`` of every
        FINISHED run in the experiment. A report failure does not fail the sweep."""
        from advirl.report import build_report  # lazy: seaborn and pandas only when a sweep ends

        experiment, out = config.tracking.experiment, sweep.root.parent / "report"
        shutil.rmtree(out, ignore_errors=True)  # a sweep dir used again: its last report is not this one
        runs, used = None, None
        if config.tracking.report_runs == "sweep":
            records = [r for r in sweep.records() if r.outcome in ("finished", "skipped")]
            runs = {r.run_id for r in records if r.run_id is not None}
            skipped = sum(r.outcome == "skipped" for r in records)
            used = f"the {len(runs)} points of sweep {parent.run_id} ({skipped} of them FINISHED before it)"
        try:
            report = build_report([experiment], parent.uri, out, runs=runs, used=used)
            store.log_artifacts(parent.run_id, out, "report")
        except Exception as err:  # the runs are safe; say what went wrong and go on
            message = one_line(err)[:500]
            log.warning("sweep report failed: %s", message)
            store.set_tags(parent.run_id, {"report_error": message})
            return
        log.info("sweep report (%s study) of %s, in %s", report.study, report.runs, out)
        for line in report.left_out:
            log.info("sweep report: left out %s", line)


def left_counts(tags: dict[str, str]) -> Counter | None:
    """The outcomes a sweep whose launcher is gone recorded in its sweep dir, where that is on
    this host and still there; ``None`` elsewhere."""
    folder = tags.get("sweep_dir")
    if tags.get(HOST) != socket.gethostname() or not folder or not SweepDir(folder).root.is_dir():
        return None
    return SweepDir(folder).outcomes()


def refuse_if_running(store: RunStore, experiment: str, name: str, started_after: StoredRun | None = None) -> None:
    """Exit (status 1, one line) if another live sweep runs in the experiment; close FAILED
    the parents whose launcher is gone. With ``started_after`` (this sweep's parent run), only
    a sweep started before it counts, and this one's parent is closed FAILED on the way out."""
    ours = (started_after.start_time, started_after.run_id) if started_after is not None else None
    for other in store.running_sweeps(experiment):
        if started_after is not None and other.run_id == started_after.run_id:
            continue
        if not launcher_alive(other.tags):  # its tags come with it: the run is written with them
            if (counts := left_counts(other.tags)) is not None:  # what its launcher could not write
                store.log(other.run_id, metrics=count_metrics(counts))
            store.close_failed(other.run_id, "its launcher stopped without closing it (killed, or its host went down)")
            continue
        if ours is not None and (other.start_time, other.run_id) > ours:
            continue  # it started after this one: it yields
        tags = other.tags
        message = (
            f"sweep {other.run_id} (pid {tags.get(PID)} on {tags.get(HOST)}) is running in experiment "
            f"'{name}': two sweeps into one experiment would both run the points they share; wait for it to "
            "end (this command then skips its FINISHED points), or use another tracking.experiment"
        )
        if started_after is not None:
            store.close_failed(started_after.run_id, f"refused: {message}")
        print(f"advirl: error: {message}", file=sys.stderr)
        raise SystemExit(1)


@contextmanager
def closing_parent_on_error(config: DictConfig) -> Iterator[None]:
    """Around the sweeper's set-up and sweep: a launcher's error (a setting it refuses, a
    cluster that will not take the jobs) closes the sweep's parent run FAILED with its
    message, which is printed alone, exit status 1 (``HYDRA_FULL_ERROR=1``: the traceback
    too); a second Ctrl-C, which stops a sweep at once, closes it FAILED too (exit status 130).
    Hydra calls the multirun-end callback only when the sweep returns, so without this the
    parent would stay RUNNING."""
    try:
        yield
    except (Exception, KeyboardInterrupt) as err:  # KeyboardInterrupt: a second Ctrl-C, stopping at once
        stop_workers()  # those started ahead that no task took
        if isinstance(err, KeyboardInterrupt):
            with suppress(Exception):
                ParentRun.fail(config, "cancelled: stopped at once by a second signal")
            print("advirl: stopped at once; the sweep's parent run is closed FAILED", file=sys.stderr)
            raise SystemExit(130) from None
        message = one_line(err)
        try:  # a job's bad config, or the launcher itself
            ParentRun.fail(config, message if isinstance(err, ConfigError) else f"the launcher failed: {message}")
        except Exception as closing:  # the store itself is the trouble: say both
            message += f" (and the sweep's parent run could not be closed: {one_line(closing)})"
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"advirl: error: {message}", file=sys.stderr)
        print("advirl: set HYDRA_FULL_ERROR=1 for the traceback", file=sys.stderr)
        raise SystemExit(1) from None
