"""``hydra/launcher=advirl`` (the default): tasks of points on local loky worker processes.

A thin layer over :mod:`advirl.launching` (what a task is, how outcomes come back) and
:mod:`advirl.workers` (the engine). Settings: ``n_jobs`` (worker processes),
``seeds_per_task`` (how many blocks of all δ of one δ-free key, differing only in the
seed, a task holds: their learner fits run in one batch; 5 by default, fewer where a
sweep would then have under two tasks a worker; 1 for a task per block),
``points_per_task`` (null; else tasks of at most this many points, within one block),
``progress`` (the progress display and summary).
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
from dataclasses import dataclass
from typing import Optional

from hydra.core.config_store import ConfigStore

from advirl.launching import TaskLauncher
from advirl.workers import LOCAL_LAUNCHER, LocalEngine


@dataclass
class AdvirlLauncherConf:
    _target_: str = LOCAL_LAUNCHER
    n_jobs: int = 2
    points_per_task: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads Optional, not unions)
    seeds_per_task: int = 5
    progress: bool = True


class AdvirlLauncher(TaskLauncher):
    def __init__(
        self,
        n_jobs: int = 2,
        points_per_task: int | None = None,
        seeds_per_task: int = 5,
        progress: bool = True,
    ) -> None:
        super().__init__(LocalEngine(n_jobs), points_per_task, seeds_per_task, progress)


ConfigStore.instance().store(group="hydra/launcher", name="advirl", node=AdvirlLauncherConf, provider="advirl")
