"""Hydra callbacks: the MLflow parent run of a multirun.

Hydra instantiates callbacks for single runs too, so MLflow is imported only inside the
multirun hooks.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from advirl import tracking
from advirl.provenance import code_version
from advirl.sweep import OUTCOMES, JobRecord, SweepDir, SweepState

if TYPE_CHECKING:
    from mlflow.tracking import MlflowClient

log = logging.getLogger(__name__)


class ParentRun(Callback):
    """Opens one parent run at multirun start and closes it with the job counts at the end.

    The experiment is created here, once, so the workers never race to create it on
    SQLite. The parent's id and the FINISHED config hashes (:class:`SweepState`) go to
    the sweep dir's mirror, where the launcher picks them up and hands them to its tasks.
    At the end the parent gets the count of each outcome the launcher recorded, and is
    FAILED if any point failed or was lost (its task died). Once a task has died the
    counts come from the store instead (:meth:`_recount`), and runs left RUNNING are
    closed as FAILED, so the experiment holds no phantom runs.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from mlflow.tracking import MlflowClient

        launch_dir = Path(config.hydra.runtime.cwd)
        uri = tracking.resolve_uri(config.tracking.uri, launch_dir, create=True)
        tracking.check_reachable(uri, config.tracking.timeout)
        client = MlflowClient(uri)
        experiment = tracking.experiment_id(client, config.tracking.experiment, uri)
        sweep_dir = launch_dir / config.hydra.sweep.dir
        overrides = " ".join(config.hydra.overrides.task)
        run = client.create_run(
            experiment,
            run_name=f"sweep {sweep_dir.name}",
            tags={
                "advirl.sweep": "true",
                "sweep_dir": str(sweep_dir),
                "overrides": overrides,
                "code_version": code_version(),
            },
        )
        finished = tracking.finished_runs(client, experiment) if config.tracking.skip_finished else {}
        SweepDir(sweep_dir).write_parent(SweepState(run.info.run_id, experiment, uri, finished))
        log.info("MLflow parent run %s in experiment '%s'", run.info.run_id, config.tracking.experiment)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        launch_dir = Path(config.hydra.runtime.cwd)
        sweep = SweepDir(launch_dir / config.hydra.sweep.dir)
        parent = sweep.parent()
        if parent is None:
            return
        from mlflow.tracking import MlflowClient

        counts = sweep.outcomes()
        client = MlflowClient(parent.uri)
        if counts.get("lost"):
            counts = self._recount(client, parent, sweep.records())
        metrics = {f"n_{k}": counts.get(k, 0) for k in OUTCOMES}
        metrics["n_jobs"] = sum(counts.values())
        tracking.log_batch(client, parent.run_id, metrics=metrics)
        if config.tracking.report and counts.get("finished", 0) + counts.get("skipped", 0):
            self._report(client, parent, config.tracking.experiment, sweep.root.parent / "report")
        status = "FAILED" if counts.get("failed", 0) + counts.get("lost", 0) else "FINISHED"
        tracking.retry_locked(lambda: client.set_terminated(parent.run_id, status=status))
        log.info("sweep done: %s", ", ".join(f"{v} {k}" for k, v in metrics.items()))

    @staticmethod
    def _recount(client: MlflowClient, parent: SweepState, records: list[JobRecord]) -> Counter:
        """Counts from the store, once a task has died: a lost task's points that finished
        before it died have their FINISHED runs (a tracking server gets each run as its
        point ends), and a run it left RUNNING is closed FAILED here and counted lost."""
        children = tracking.search_all(client, parent.experiment_id, f"tags.mlflow.parentRunId = '{parent.run_id}'")
        for run in children:
            if run.info.status == "RUNNING":
                client.set_tag(run.info.run_id, "error", "lost: its task died before the run was closed")
                client.set_terminated(run.info.run_id, status="FAILED")
        counts: Counter = Counter(
            skipped=sum(r.outcome == "skipped" for r in records),
            finished=sum(run.info.status == "FINISHED" for run in children),
            failed=sum(run.info.status == "FAILED" for run in children)
            + sum(r.outcome == "failed" and r.run_id is None for r in records),  # no run: a bad override
        )
        counts["lost"] = len(records) - sum(counts.values())
        return counts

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
