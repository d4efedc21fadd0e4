"""``hydra/launcher=advirl`` (the default): tasks of points on local loky workers, as
Hydra's joblib launcher runs jobs (:mod:`.base` says what a task is).

Each worker composes every signature once and derives its jobs from it
(:class:`advirl.tasks.Composer`).

Settings: ``n_jobs`` (worker processes, loky), ``seeds_per_task`` (how many blocks of
all δ of one δ-free key, differing only in the seed, a task holds: their learner fits
run in one batch; 5 by default, fewer where a sweep would then have under two tasks a
worker; 1 for a task per block),
``points_per_task`` (null; else tasks of at most this many points, within one
block), ``progress`` (the progress display and summary).
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Optional

from hydra.core.config_store import ConfigStore

from hydra_plugins.advirl_launcher.base import Finished, TaskLauncher


@dataclass
class AdvirlLauncherConf:
    _target_: str = "hydra_plugins.advirl_launcher.launcher.AdvirlLauncher"
    n_jobs: int = 2
    points_per_task: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads Optional, not unions)
    seeds_per_task: int = 5
    progress: bool = True


class AdvirlLauncher(TaskLauncher):
    def __init__(
        self, n_jobs: int = 2, points_per_task: int | None = None, seeds_per_task: int = 5, progress: bool = True
    ) -> None:
        if n_jobs == 0 or n_jobs < -1:
            raise ValueError(f"hydra.launcher.n_jobs: must be a positive number of workers or -1, got {n_jobs}")
        super().__init__(points_per_task, seeds_per_task, progress)
        self.n_jobs = n_jobs

    def workers(self) -> int:
        return self.n_jobs if self.n_jobs > 0 else os.cpu_count() or 1

    def min_tasks(self) -> int:
        # At least two tasks a worker, so that a small sweep still keeps every worker busy.
        return 2 * self.workers()

    def run_tasks(self, tasks: list[Any], args: tuple[Any, ...]) -> Iterator[Finished]:
        from joblib import Parallel, delayed
        from joblib.externals.loky import get_reusable_executor

        from advirl.tasks import run_task

        # Each task dispatched to a worker carries its own copy of the arguments.
        calls = (delayed(run_task)(task, *args) for task in tasks)
        try:
            for results in Parallel(n_jobs=self.n_jobs, backend="loky", return_as="generator_unordered")(calls):
                yield None, results
        except Exception as err:  # a worker died: loky cannot say which tasks went with it
            yield None, err
        finally:
            if self.workers() > 1:  # joblib runs one worker's tasks in this process
                # The workers are idle: killing them (and removing joblib's temporary folder)
                # takes milliseconds, where loky's graceful shutdown at interpreter exit takes
                # ~0.5 s, each worker tearing its modules down. ``reuse=True``: the executor
                # joblib made for this sweep, as it is (a joblib ``MemmappingExecutor``).
                get_reusable_executor(reuse=True).terminate(kill_workers=True)


ConfigStore.instance().store(group="hydra/launcher", name="advirl", node=AdvirlLauncherConf, provider="advirl")
