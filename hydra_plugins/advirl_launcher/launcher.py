"""``hydra/launcher=advirl``: Hydra's joblib launcher, handing out blocks of points.

Jobs that share their δ-free part go to one worker as one task
(:func:`advirl.tasks.group_jobs`), each worker composes every signature once and derives
its jobs from it (:class:`advirl.tasks.Composer`), and the jobs run without Hydra's
per-job output directory and log files, which would hold nothing new: each point's
config, metrics and figures go to its MLflow run. Per-job Hydra callbacks
(``on_job_start``/``on_job_end``) are not called; multirun callbacks are.

Settings: ``n_jobs`` (worker processes, loky), ``seeds_per_task`` (how many blocks of
all δ of one δ-free key, differing only in the seed, a task holds: their learner fits
run in one batch; 5 by default, fewer where a sweep would then have under two tasks a
worker; 1 for a task per block),
``points_per_task`` (null; else tasks of at most this many points, within one
block), ``progress`` (the progress display and summary).
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

log = logging.getLogger(__name__)


@dataclass
class AdvirlLauncherConf:
    _target_: str = "hydra_plugins.advirl_launcher.launcher.AdvirlLauncher"
    n_jobs: int = 2
    points_per_task: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads Optional, not unions)
    seeds_per_task: int = 5
    progress: bool = True


class AdvirlLauncher(Launcher):
    def __init__(
        self, n_jobs: int = 2, points_per_task: int | None = None, seeds_per_task: int = 5, progress: bool = True
    ) -> None:
        if n_jobs == 0 or n_jobs < -1:
            raise ValueError(f"hydra.launcher.n_jobs: must be a positive number of workers or -1, got {n_jobs}")
        if seeds_per_task < 1:
            raise ValueError(f"hydra.launcher.seeds_per_task: must be >= 1, got {seeds_per_task}")
        self.n_jobs, self.points_per_task, self.progress = n_jobs, points_per_task, progress
        self.seeds_per_task = seeds_per_task
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context = config, hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from joblib import Parallel, delayed

        from advirl.progress import SweepProgress
        from advirl.tasks import OverrideSplitter, group_jobs, run_task

        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        loader = self.hydra_context.config_loader
        launch_dir = Path(str(self.config.hydra.runtime.cwd))
        sweep_dir = launch_dir / str(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        splitter = OverrideSplitter(loader)
        workers = self.n_jobs if self.n_jobs > 0 else os.cpu_count() or 1
        # At least two tasks a worker, so that a small sweep still keeps every worker busy.
        tasks = group_jobs(
            job_overrides, initial_job_idx, splitter, self.points_per_task, self.seeds_per_task, 2 * workers
        )
        log.info("advirl launcher: %d points in %d tasks on %d workers, sweep dir %s",
                 len(job_overrides), len(tasks), self.n_jobs, sweep_dir)  # fmt: skip
        progress = SweepProgress(len(job_overrides), self.n_jobs) if self.progress else None
        state = Singleton.get_state()
        outcomes: dict[int, Any] = {}
        # The task dispatched to a worker carries its own copy of the master config and loader.
        calls = (delayed(run_task)(task, self.config, loader, str(launch_dir), str(sweep_dir), state) for task in tasks)
        for results in Parallel(n_jobs=self.n_jobs, backend="loky", return_as="generator_unordered")(calls):
            for num, outcome in results:
                outcomes[num] = outcome
                if progress:
                    progress.update(outcome.outcome)
        if progress:
            progress.close()
        returns = []
        for i, overrides in enumerate(job_overrides):
            ret = JobReturn(overrides=list(overrides), status=JobStatus.COMPLETED, working_dir=str(launch_dir))
            ret.return_value = outcomes[initial_job_idx + i].value
            returns.append(ret)
        return returns


ConfigStore.instance().store(group="hydra/launcher", name="advirl", node=AdvirlLauncherConf, provider="advirl")
