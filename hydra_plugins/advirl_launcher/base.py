"""What every advirl launcher shares: jobs grouped into tasks, outcomes back from the engine.

A launcher first leaves out the points already FINISHED in the store (resume: their
config hashes are in the sweep's :class:`~advirl.sweep.SweepState`), so a task is handed
out only if it has points to run. It groups the rest into tasks
(:func:`advirl.tasks.group_jobs`) and hands each task, with everything it needs (the
master config, Hydra's config loader and singletons, the sweep's state), to an engine:
loky here, submitit (SLURM, local processes) or Ray in :mod:`.cluster`. A task writes each
point's run as the point ends, and its outcomes come back as its return value, never
through files, so workers need no storage shared with the launching host.

A task that dies (a killed worker, a cancelled SLURM job) or is cancelled does not return
them all: its points that are not accounted for are looked up in the store, so the points
it finished count as finished, and only the rest are ``lost`` (a run it left RUNNING, on a
tracking server, is closed FAILED). The sweep goes on; the parent run then ends FAILED, and
re-running the command runs just the lost points.

SIGINT (Ctrl-C) or SIGTERM of the launching process cancels the sweep: the engine cancels
its tasks (each writes the run it is writing, then stops), their outcomes are collected as
above, the tasks never started are ``lost``, and the parent ends FAILED. A second signal
stops at once.

Per-job Hydra callbacks (``on_job_start``/``on_job_end``) are not called, and no per-job
output directory or log file is written (each point's config, metrics and figures are
in its MLflow run); multirun callbacks are called.
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
import contextlib
import logging
import signal
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Optional, Union

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

log = logging.getLogger(__name__)

#: What an engine yields for each task: the task and its results, or the error that lost it.
Finished = tuple[Any, Union[list, BaseException]]  # noqa: UP007 (a runtime alias)


class Cancel:
    """Set by SIGINT or SIGTERM of the launching process (:meth:`TaskLauncher.launch`)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: Optional[int] = None  # noqa: UP045

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self, signum: int) -> None:
        self.signum = signum
        self.event.set()

    @contextlib.contextmanager
    def on_signals(self) -> Iterator[None]:
        """The first signal sets this; a second one raises ``KeyboardInterrupt`` at once."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: Any) -> None:
            if self.event.is_set():
                raise KeyboardInterrupt
            self.set(signum)
            log.warning("%s: cancelling the sweep (again to stop at once)", signal.Signals(signum).name)

        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)


class TaskNotRun(Exception):
    """A task the engine never started (the sweep was cancelled first)."""


class TaskLauncher(Launcher):
    """Groups jobs into tasks and runs them through :meth:`run_tasks` (one engine a subclass).

    Args:
        points_per_task: at most this many points a task, within one block (``None``:
            whole blocks, merged by seed).
        seeds_per_task: how many blocks that differ only in the seed a task holds.
        progress: the progress display and the end-of-sweep summary.
    """

    def __init__(self, points_per_task: Optional[int], seeds_per_task: int, progress: bool) -> None:  # noqa: UP045
        if points_per_task is not None and points_per_task < 1:
            raise ValueError(f"hydra.launcher.points_per_task: must be >= 1 or null, got {points_per_task}")
        if seeds_per_task < 1:
            raise ValueError(f"hydra.launcher.seeds_per_task: must be >= 1, got {seeds_per_task}")
        self.points_per_task, self.seeds_per_task, self.progress = points_per_task, seeds_per_task, progress
        self.config: Optional[DictConfig] = None  # noqa: UP045
        self.hydra_context: Optional[HydraContext] = None  # noqa: UP045

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context = config, hydra_context

    #: Whether tasks may run on other hosts than the launching one (a cluster).
    many_hosts = False

    def workers(self) -> int:
        """How many tasks may run at once at most (for the progress display)."""
        raise NotImplementedError

    def min_tasks(self) -> int:
        """Split seeds across tasks where a sweep would otherwise have fewer tasks than this."""
        return 1

    def run_tasks(self, tasks: list[Any], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        """Run ``advirl.tasks.run_task(task, *args)`` for every task; yield each as it ends.
        Once ``cancel`` is set, cancel the tasks and yield each as it then ends."""
        raise NotImplementedError

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from advirl.progress import SweepProgress
        from advirl.sweep import JobRecord, SweepDir
        from advirl.tasks import Composer, OverrideSplitter, delta_free, finished_jobs, group_jobs

        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        loader = self.hydra_context.config_loader
        launch_dir = Path(str(self.config.hydra.runtime.cwd))
        sweep_dir = launch_dir / str(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        mirror = SweepDir(sweep_dir)
        parent = mirror.parent()
        splitter = OverrideSplitter(loader)
        composer = Composer(loader, self.config)
        values: dict[int, Any] = {}
        cancel = Cancel()
        with cancel.on_signals():
            done: dict[int, str] = {}
            if parent is not None and parent.finished:  # a resume: hand out only what is left
                done = finished_jobs(job_overrides, initial_job_idx, composer, splitter, parent)
            tasks = group_jobs(
                job_overrides, initial_job_idx, splitter, self.points_per_task, self.seeds_per_task, self.min_tasks(),
                skip=done, delta_free=delta_free(composer),
            )  # fmt: skip
            log.info("%s: %d points (%d already FINISHED) in %d tasks, sweep dir %s",
                     type(self).__name__, len(job_overrides), len(done), len(tasks), sweep_dir)  # fmt: skip
            if self.many_hosts and str(self.config.tracking.uri).startswith("sqlite:"):
                log.warning("tracking.uri=%s: a SQLite store is for one host (and not safe on a network "
                            "filesystem); with tasks on several nodes, start a tracking server "
                            "(python scripts/tracking_server.py start) and pass its tracking.uri",
                            self.config.tracking.uri)  # fmt: skip
            args = (self.config, loader, str(launch_dir), parent, Singleton.get_state())
            progress = SweepProgress(len(job_overrides), min(self.workers(), len(tasks))) if self.progress else None
            self._record(mirror, progress, [JobRecord(num, "skipped", run_id) for num, run_id in done.items()])
            for task, results in self.run_tasks(tasks, args, cancel) if tasks else ():
                found, task_values = outcomes(task, results, parent)
                values |= task_values
                self._record(mirror, progress, found)
        if cancel.signum is not None:
            mirror.write_cancelled(cancel.signum)
        if progress:
            progress.close()
        returns = []
        for i, overrides in enumerate(job_overrides):
            # A failed or lost point is COMPLETED for Hydra, so the sweep goes on; its
            # outcome is in the sweep dir and, for a failed one, in its FAILED run.
            ret = JobReturn(overrides=list(overrides), status=JobStatus.COMPLETED, working_dir=str(launch_dir))
            ret.return_value = values.get(initial_job_idx + i)
            returns.append(ret)
        return returns

    @staticmethod
    def _record(mirror: Any, progress: Any, records: list) -> None:
        mirror.record(records)
        for record in records:
            if progress:
                progress.update(record.outcome)


def outcomes(task: Any, results: Union[list, BaseException], parent: Any) -> tuple[list, dict[int, Any]]:  # noqa: UP007
    """A task's job records and return values. Jobs it did not account for (it died, or
    was cancelled) are looked up in the store: a run it wrote is its outcome, a run left
    RUNNING is closed FAILED, and a job without a run is lost."""
    from advirl.app import one_line
    from advirl.run_store import job_runs
    from advirl.sweep import JobRecord

    values: dict[int, Any] = {}
    if isinstance(results, TaskNotRun):
        found = {job.num: JobRecord(job.num, "lost", error=f"lost: {results}") for job in task.jobs}
    elif isinstance(results, BaseException):
        message = f"lost: its task died ({one_line(results)})"
        found = {job.num: JobRecord(job.num, "lost", error=message) for job in task.jobs}
    else:
        found = {num: outcome.record(num) for num, outcome in results}
        values = {num: outcome.value for num, outcome in results if outcome.value is not None}
    lost = [num for num, record in found.items() if record.outcome == "lost"]
    if lost:
        log.warning("%d of a task's %d points not accounted for: %s", len(lost), len(found), found[lost[0]].error)
    if lost and parent is not None:
        written = job_runs(parent.uri, parent, lost)
        for num, (run_id, status) in written.items():
            if status in ("FINISHED", "FAILED"):
                outcome = "finished" if status == "FINISHED" else "failed"
                error = None if status == "FINISHED" else "see its run's error tag"
                found[num] = JobRecord(num, outcome, run_id, error)
            else:
                close_lost_run(parent.uri, run_id, found[num].error or "lost")
                found[num] = JobRecord(num, "lost", run_id, found[num].error)
    return list(found.values()), values


def close_lost_run(uri: str, run_id: str, error: str) -> None:
    """Close a run its dead task left RUNNING (only the client's writes leave one), FAILED."""
    from mlflow.tracking import MlflowClient

    from advirl.callbacks import close_failed

    close_failed(MlflowClient(uri), run_id, f"{error}; the run was left unfinished")
