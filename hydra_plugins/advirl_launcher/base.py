"""What every advirl launcher shares: jobs grouped into tasks, outcomes back from the engine.

A launcher groups the sweep's jobs into tasks (:func:`advirl.tasks.group_jobs`) and
hands each task, with everything it needs (the master config, Hydra's config loader and
singletons, the sweep's :class:`~advirl.sweep.SweepState`), to an engine: loky here,
submitit (SLURM, local processes) or Ray in :mod:`.cluster`. A task's outcomes come back
as its return value, never through files, so workers need no storage shared with the
launching host. A task that dies (a cancelled SLURM job, a killed worker) loses its
points: they are recorded ``lost`` and the sweep goes on; the parent run then ends
FAILED, and resuming runs them again.

Per-job Hydra callbacks (``on_job_start``/``on_job_end``) are not called, and no per-job
output directory or log file is written (each point's config, metrics and figures are
in its MLflow run); multirun callbacks are called.
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Optional, Union

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

log = logging.getLogger(__name__)

#: What an engine yields for each task: the task (or ``None``) and its results, or the
#: error that lost it; ``None`` with an error: the engine lost every task whose results
#: had not yet come back.
Finished = tuple[Any | None, Union[list, BaseException]]  # noqa: UP007 (a runtime alias)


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
        """How many tasks may run at once (for the progress display)."""
        raise NotImplementedError

    def min_tasks(self) -> int:
        """Split seeds across tasks where a sweep would otherwise have fewer tasks than this."""
        return 1

    def run_tasks(self, tasks: list[Any], args: tuple[Any, ...]) -> Iterator[Finished]:
        """Run ``advirl.tasks.run_task(task, *args)`` for every task; yield each as it ends."""
        raise NotImplementedError

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from advirl.app import one_line
        from advirl.progress import SweepProgress
        from advirl.sweep import JobRecord, SweepDir
        from advirl.tasks import OverrideSplitter, group_jobs

        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        loader = self.hydra_context.config_loader
        launch_dir = Path(str(self.config.hydra.runtime.cwd))
        sweep_dir = launch_dir / str(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        splitter = OverrideSplitter(loader)
        tasks = group_jobs(
            job_overrides, initial_job_idx, splitter, self.points_per_task, self.seeds_per_task, self.min_tasks()
        )
        log.info("%s: %d points in %d tasks, sweep dir %s",
                 type(self).__name__, len(job_overrides), len(tasks), sweep_dir)  # fmt: skip
        if self.many_hosts and str(self.config.tracking.uri).startswith("sqlite:"):
            log.warning("tracking.uri=%s: a SQLite store is for one host (and not safe on a network "
                        "filesystem); with tasks on several nodes, start a tracking server "
                        "(python scripts/tracking_server.py start) and pass its tracking.uri",
                        self.config.tracking.uri)  # fmt: skip
        mirror = SweepDir(sweep_dir)
        args = (self.config, loader, str(launch_dir), mirror.parent(), Singleton.get_state())
        at_once = min(self.workers(), len(tasks))
        progress = SweepProgress(len(job_overrides), at_once) if self.progress else None
        values: dict[int, Any] = {}
        for task, results in self.run_tasks(tasks, args):
            if isinstance(results, BaseException):
                lost = task.jobs if task is not None else [job for t in tasks for job in t.jobs]
                message = f"lost: its task died ({one_line(results)})"
                records = [JobRecord(job.num, "lost", error=message) for job in lost if job.num not in values]
                log.warning("%d points %s", len(records), message)
            else:
                records = [outcome.record(num) for num, outcome in results]
                values |= {num: outcome.value for num, outcome in results}
            mirror.record(records)
            for record in records:
                values.setdefault(record.num, None)
                if progress:
                    progress.update(record.outcome)
        if progress:
            progress.close()
        returns = []
        for i, overrides in enumerate(job_overrides):
            # A failed or lost point is COMPLETED for Hydra, so the sweep goes on; its
            # outcome is in the sweep dir and, for a failed one, in its FAILED run.
            ret = JobReturn(overrides=list(overrides), status=JobStatus.COMPLETED, working_dir=str(launch_dir))
            ret.return_value = values[initial_job_idx + i]
            returns.append(ret)
        return returns
