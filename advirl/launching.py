"""What every advirl launcher does: jobs grouped into tasks, run by an engine, outcomes back.

A launcher first leaves out the points already FINISHED in the store (resume: their
config hashes are in the sweep's :class:`~advirl.sweep.SweepState`), so a task is handed
out only if it has points to run. It groups the rest into tasks
(:func:`advirl.tasks.group_jobs`) and hands each task, with everything it needs (the
master config, Hydra's config loader and singletons, the sweep's state), to an
:class:`Engine`: loky workers (:mod:`advirl.workers`), submitit (SLURM, local processes) or
Ray (:mod:`advirl.clusters`). A task writes each point's run as the point ends, and its
outcomes come back as its return value, never through files, so workers need no storage
shared with the launching host. A task that dies is reconciled with the store
(:func:`advirl.sweep.task_outcomes`): the sweep goes on, the parent run then ends FAILED,
and re-running the command runs just the lost points.

SIGINT (Ctrl-C) or SIGTERM of the launching process cancels the sweep: the engine cancels
its tasks (each writes the run it is writing, then stops), their outcomes are collected as
above, the tasks never started are ``lost``, and the parent ends FAILED. A second signal
stops at once.

Per-job Hydra callbacks (``on_job_start``/``on_job_end``) are not called, and no per-job
output directory or log file is written (each point's config, metrics and figures are
in its MLflow run); multirun callbacks are called. Hydra's plugins
(``hydra_plugins/advirl_launcher``) are this class with an engine and its settings.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

from advirl.errors import ConfigError, one_line
from advirl.points import PointCache
from advirl.progress import SweepProgress
from advirl.stages import validate
from advirl.sweep import JobOutcome, SweepDir, task_outcomes
from advirl.tasks import Composer, Job, OverrideSplitter, Task, delta_free, finished_jobs, group_jobs

log = logging.getLogger(__name__)

#: What an engine yields for each task: the task and its outcomes, or the error that lost it.
Finished = tuple[Task, list[JobOutcome] | BaseException]


class Cancel:
    """Set by SIGINT or SIGTERM of the launching process (:meth:`TaskLauncher.launch`)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None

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


class Engine(Protocol):
    """Runs tasks somewhere: ``advirl.tasks.run_task(task, *args)`` for each."""

    #: Whether tasks may run on other hosts than the launching one (a cluster).
    many_hosts: bool

    def workers(self) -> int:
        """How many tasks may run at once at most (for the progress display)."""
        ...

    def min_tasks(self) -> int:
        """Split seeds across tasks where a sweep would otherwise have fewer tasks than this."""
        ...

    def run_tasks(self, tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        """Run every task; yield each as it ends. Once ``cancel`` is set, cancel the tasks
        and yield each as it then ends."""
        ...


class TaskLauncher(Launcher):
    """Groups jobs into tasks and runs them on an :class:`Engine` (module docstring).

    Args:
        engine: where the tasks run.
        points_per_task: at most this many points a task, within one block (``None``:
            whole blocks, merged by seed).
        seeds_per_task: how many blocks that differ only in the seed a task holds.
        progress: the progress display and the end-of-sweep summary.
    """

    def __init__(self, engine: Engine, points_per_task: int | None, seeds_per_task: int, progress: bool) -> None:
        if points_per_task is not None and points_per_task < 1:
            raise ValueError(f"hydra.launcher.points_per_task: must be >= 1 or null, got {points_per_task}")
        if seeds_per_task < 1:
            raise ValueError(f"hydra.launcher.seeds_per_task: must be >= 1, got {seeds_per_task}")
        self.engine = engine
        self.points_per_task, self.seeds_per_task, self.progress = points_per_task, seeds_per_task, progress
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context = config, hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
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
        values: dict[int, float] = {}
        cancel = Cancel()
        with cancel.on_signals():
            check_jobs(job_overrides, initial_job_idx, composer, splitter)
            done: dict[int, str] = {}
            if parent is not None and parent.finished:  # a resume: hand out only what is left
                done = finished_jobs(job_overrides, initial_job_idx, composer, splitter, parent, PointCache())
            tasks = group_jobs(
                job_overrides,
                initial_job_idx,
                splitter,
                self.points_per_task,
                self.seeds_per_task,
                self.engine.min_tasks(),
                skip=done,
                delta_free=delta_free(composer),
            )
            log.info(
                "%s: %d points (%d already FINISHED) in %d tasks, sweep dir %s",
                type(self).__name__,
                len(job_overrides),
                len(done),
                len(tasks),
                sweep_dir,
            )
            if self.engine.many_hosts and str(self.config.tracking.uri).startswith("sqlite:"):
                log.warning(
                    "tracking.uri=%s: a SQLite store is for one host (and not safe on a network filesystem); "
                    "with tasks on several nodes, start a tracking server (python scripts/tracking_server.py "
                    "start) and pass its tracking.uri",
                    self.config.tracking.uri,
                )
            args = (self.config, loader, str(launch_dir), parent, Singleton.get_state())
            workers = min(self.engine.workers(), len(tasks))
            progress = SweepProgress(len(job_overrides), workers) if self.progress else None
            _record(mirror, progress, [JobOutcome(num, "skipped", run_id) for num, run_id in done.items()])
            for task, results in self.engine.run_tasks(tasks, args, cancel) if tasks else ():
                found = task_outcomes([job.num for job in task.jobs], results, parent, self.config.tracking.outage)
                if not isinstance(results, BaseException):
                    values |= {o.num: o.value for o in results if o.value is not None}
                _record(mirror, progress, found)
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


def check_jobs(
    job_overrides: Sequence[Sequence[str]], initial_job_idx: int, composer: Composer, splitter: OverrideSplitter
) -> None:
    """Check the sweep's configs before any point runs, as a single run checks its own
    (:func:`advirl.stages.validate`): one job for each override value the sweep takes, the
    first that takes it, which meets every value of every swept key. What depends on two
    values at once (an ε below a world's ε_min) still fails its points, each a FAILED run.

    Raises:
        ConfigError: the first bad job, named with its overrides and what is wrong (with
            ``hydra.sweeper.max_batch_size``, the jobs of each batch as it comes).
    """
    ran = "no point has run" if initial_job_idx == 0 else f"no point from job {initial_job_idx} on has run"
    seen: set[str] = set()
    for i, overrides in enumerate(job_overrides):
        if seen.issuperset(overrides):
            continue
        seen.update(overrides)
        job = Job(initial_job_idx + i, tuple(overrides))
        try:
            validate(composer.job_config(splitter.signature(overrides), job)[0])
        except Exception as err:
            raise ConfigError(f"job {job.num} ({' '.join(overrides)}): {one_line(err)}; {ran}") from err


def _record(mirror: SweepDir, progress: SweepProgress | None, outcomes: list[JobOutcome]) -> None:
    mirror.record(outcomes)
    for outcome in outcomes:
        if progress:
            progress.update(outcome.outcome, outcome.error)
