"""Hydra callbacks: the MLflow parent run of a multirun.

Hydra instantiates callbacks for single runs too, so MLflow is imported only inside the
multirun hooks.
"""

from __future__ import annotations

import logging
import signal
import sys
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from advirl import tracking
from advirl.provenance import code_version
from advirl.sweep import HOST, OUTCOMES, PID, Heartbeat, SweepDir, SweepState, launcher_alive, launcher_tags

if TYPE_CHECKING:
    from mlflow.tracking import MlflowClient

log = logging.getLogger(__name__)


#: How a sweep ended, for the process's exit status (``advirl.__main__``, docs/guide/errors.md,
#: "Exit status"): 0 every point finished or was skipped, 3 some failed, 4 some were lost
#: (their task died), 128 + the signal when it was cancelled. 1 is any error before or
#: outside the points (a config error, a launcher that cannot start), as Hydra exits.
EXIT_FAILED, EXIT_LOST = 3, 4
exit_status = 0
#: The running sweeps' heartbeats, by parent run id.
_HEARTBEATS: dict[str, Heartbeat] = {}


def finished_runs(client: MlflowClient, uri: str, experiment: str) -> dict[str, str]:
    """``{config hash: run id}`` of the experiment's FINISHED runs: straight from a SQLite store, else the client's."""
    from advirl.run_store import finished_hashes

    found = finished_hashes(uri, experiment)
    return found if found is not None else tracking.finished_runs(client, experiment)


def start_workers(config: DictConfig) -> None:
    """Start advirl's local launcher's workers ahead, when it is the sweep's launcher."""
    from hydra_plugins.advirl_launcher.launcher import start_workers as start

    start(config)


def sweep_exit_status(counts: Counter, cancelled: int | None) -> int:
    if cancelled is not None:
        return 128 + cancelled
    return EXIT_LOST if counts.get("lost") else EXIT_FAILED if counts.get("failed") else 0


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
        except Exception as err:
            print(f"advirl: error: the sweep cannot start: {err}", file=sys.stderr)
            raise SystemExit(1) from err

    def _start(self, config: DictConfig) -> None:
        start_workers(config)  # their imports overlap MLflow's and the parent run's creation
        from mlflow.tracking import MlflowClient

        launch_dir = Path(config.hydra.runtime.cwd)
        uri = tracking.resolve_uri(config.tracking.uri, launch_dir, create=True)
        tracking.check_reachable(uri, config.tracking.timeout)
        client = MlflowClient(uri)
        name = config.tracking.experiment
        experiment = tracking.experiment_id(client, name, uri)
        refuse_if_running(client, experiment, name)
        sweep_dir = launch_dir / config.hydra.sweep.dir
        overrides = " ".join(config.hydra.overrides.task)
        tags = {"advirl.sweep": "true", "sweep_dir": str(sweep_dir), "overrides": overrides,
                "code_version": code_version()} | launcher_tags()  # fmt: skip
        run = client.create_run(experiment, run_name=f"sweep {sweep_dir.name}", tags=tags)
        # Two sweeps started at the same moment both pass the check above: the later one yields.
        refuse_if_running(client, experiment, name, started_after=run)
        finished = finished_runs(client, uri, experiment) if config.tracking.skip_finished else {}
        state = SweepState(run.info.run_id, experiment, uri, finished)
        SweepDir(sweep_dir).write_parent(state)
        # Until the sweep ends, its report included. Kept out of the callback, which Hydra's
        # joblib launcher pickles for its workers.
        _HEARTBEATS[state.run_id] = Heartbeat(state).start()
        log.info("MLflow parent run %s in experiment '%s'", run.info.run_id, name)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        global exit_status
        launch_dir = Path(config.hydra.runtime.cwd)
        sweep = SweepDir(launch_dir / config.hydra.sweep.dir)
        parent = sweep.parent()
        if parent is None:
            return
        from mlflow.tracking import MlflowClient

        if (heartbeat := _HEARTBEATS.pop(parent.run_id, None)) is not None:
            heartbeat.stop()  # the status below says whether the sweep is done
        counts = sweep.outcomes()
        cancelled = sweep.cancelled()
        client = MlflowClient(parent.uri)
        metrics = {f"n_{k}": counts.get(k, 0) for k in OUTCOMES}
        metrics["n_jobs"] = sum(counts.values())
        tags = {"cancelled": signal.Signals(cancelled).name} if cancelled is not None else {}
        tracking.log_batch(client, parent.run_id, metrics=metrics, tags=tags)
        done = counts.get("finished", 0) + counts.get("skipped", 0)
        if config.tracking.report and done and cancelled is None:
            self._report(client, parent, config.tracking.experiment, sweep.root.parent / "report")
        exit_status = sweep_exit_status(counts, cancelled)
        status = "FAILED" if exit_status else "FINISHED"
        tracking.retry_locked(lambda: client.set_terminated(parent.run_id, status=status))
        log.info("sweep done: %s", ", ".join(f"{v} {k}" for k, v in metrics.items()))

    @staticmethod
    def fail(config: DictConfig, message: str) -> None:
        """Close the sweep's parent run FAILED with ``message`` (a launcher that could not
        run its tasks); nothing if the sweep has no parent yet."""
        parent = SweepDir(Path(config.hydra.runtime.cwd) / config.hydra.sweep.dir).parent()
        if parent is None:
            return
        from mlflow.tracking import MlflowClient

        close_failed(MlflowClient(parent.uri), parent.run_id, message)

    @staticmethod
    def _report(client: MlflowClient, parent: SweepState, experiment: str, out: Path) -> None:
        """Sweep figures and claims, logged to the parent run; a report failure does not fail the sweep."""
        from advirl.report import build_report  # seaborn and pandas only when a sweep ends

        try:
            build_report([experiment], parent.uri, out)
            client.log_artifacts(parent.run_id, str(out), artifact_path="report")
        except Exception as err:  # the runs are safe; say what went wrong and go on
            message = str(err)[:500]
            log.warning("sweep report failed: %s", message)
            tracking.retry_locked(lambda: client.set_tag(parent.run_id, "report_error", message))


def refuse_if_running(client: MlflowClient, experiment: str, name: str, started_after: Any = None) -> None:
    """Exit (status 1, one line) if another live sweep runs in the experiment; close FAILED
    the parents whose launcher is gone. With ``started_after`` (this sweep's parent run), only
    a sweep started before it counts, and this one's parent is closed FAILED on the way out."""
    running = tracking.search_all(client, experiment, "tags.advirl.sweep = 'true' and attributes.status = 'RUNNING'")
    for other in running:
        if started_after is not None and other.info.run_id == started_after.info.run_id:
            continue
        if not launcher_alive(other.data.tags):  # its tags come with it: create_run writes them at once
            close_failed(
                client, other.info.run_id, "its launcher stopped without closing it (killed, or its host went down)"
            )
            continue
        if started_after is not None:
            ours = (started_after.info.start_time, started_after.info.run_id)
            if (other.info.start_time, other.info.run_id) > ours:
                continue  # it started after this one: it yields
        tags = other.data.tags
        message = (
            f"sweep {other.info.run_id} (pid {tags.get(PID)} on {tags.get(HOST)}) is running in experiment "
            f"'{name}': two sweeps into one experiment would both run the points they share; wait for it to "
            "end (this command then skips its FINISHED points), or use another tracking.experiment"
        )
        if started_after is not None:
            close_failed(client, started_after.info.run_id, f"refused: {message}")
        print(f"advirl: error: {message}", file=sys.stderr)
        raise SystemExit(1)


def close_failed(client: MlflowClient, run_id: str, error: str) -> None:
    """End a run FAILED with ``error`` in its ``error`` tag."""
    tracking.retry_locked(lambda: client.set_tag(run_id, "error", error[:5000]))
    tracking.retry_locked(lambda: client.set_terminated(run_id, status="FAILED"))
