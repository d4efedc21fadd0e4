"""``hydra/launcher=slurm``, ``submitit_local`` and ``ray``: tasks of points on a cluster.

A thin layer over :mod:`advirl.launching` and the engines of :mod:`advirl.clusters`, which
say what each needs and does. The settings are hydra-submitit-launcher's (its schemas,
where it is installed) and hydra-ray-launcher's names (``ray.init``, ``ray.remote``), with
advirl's task settings (``points_per_task``, ``seeds_per_task``, ``progress``).
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.plugins.search_path_plugin import SearchPathPlugin
from omegaconf import OmegaConf

from advirl.clusters import CLUSTER_EXTRA, RayEngine, SlurmEngine, SubmititLocalEngine
from advirl.launching import TaskLauncher


@dataclass
class Tasks:
    """The task settings every advirl launcher has (see :class:`advirl.launching.TaskLauncher`)."""

    points_per_task: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads Optional, not unions)
    seeds_per_task: int = 5
    progress: bool = True


def _missing_extra(**_: Any) -> None:
    raise ImportError(CLUSTER_EXTRA)


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


@dataclass
class RayConf:
    """``ray.init(**init)`` and ``ray.remote(**remote)``, named as in hydra-ray-launcher."""

    init: dict[str, Any] = field(default_factory=lambda: {"address": "auto"})
    remote: dict[str, Any] = field(default_factory=lambda: {"num_cpus": 1, "max_retries": 0})


@dataclass
class RayLauncherConf(Tasks):
    _target_: str = "hydra_plugins.advirl_launcher.cluster.RayLauncher"
    ray: RayConf = field(default_factory=RayConf)


NODES: dict[str, Any] = {"ray": RayLauncherConf}
SHARED: set = set()  # the settings every submitit executor takes, by name
try:
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf, LocalQueueConf, SlurmQueueConf
except ImportError:  # registered anyway, so that choosing one says what to install
    for name in ("slurm", "submitit_local"):
        NODES[name] = {"_target_": "hydra_plugins.advirl_launcher.cluster._missing_extra"}
else:

    @dataclass
    class SlurmConf(SlurmQueueConf, Tasks):
        _target_: str = "hydra_plugins.advirl_launcher.cluster.SlurmLauncher"
        cpus_per_task: Optional[int] = 1  # noqa: UP045 (a point runs on one thread)
        mem_gb: Optional[int] = 2  # noqa: UP045 (a worker peaks under 0.5 GB)
        name: str = "advirl"  # what squeue shows (Hydra's job name is __main__ under python -m)

    @dataclass
    class SubmititLocalConf(LocalQueueConf, Tasks):
        _target_: str = "hydra_plugins.advirl_launcher.cluster.SubmititLocalLauncher"
        cpus_per_task: Optional[int] = 1  # noqa: UP045
        tasks_at_once: int = 2

    NODES |= {"slurm": SlurmConf, "submitit_local": SubmititLocalConf}
    SHARED = set(OmegaConf.structured(BaseQueueConf).keys())


def register() -> None:
    for name, node in NODES.items():
        ConfigStore.instance().store(group="hydra/launcher", name=name, node=node, provider="advirl")


class RegisterLaunchers(SearchPathPlugin):
    """Registers the launchers again once every plugin module has been imported.

    hydra-submitit-launcher and hydra-ray-launcher register ``submitit_local`` and ``ray``
    for their one-job-a-point launchers, and Hydra's plugin scan runs their modules after
    this one, so their nodes would replace these. Hydra asks its search-path plugins for
    their paths after the scan and before any composition: the last word is then ours.
    """

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        register()


register()


class SlurmLauncher(TaskLauncher):
    def __init__(self, points_per_task: Optional[int], seeds_per_task: int, progress: bool, **params: Any) -> None:  # noqa: UP045
        engine = SlurmEngine({k: _plain(v) for k, v in params.items()}, SHARED)
        super().__init__(engine, points_per_task, seeds_per_task, progress)


class SubmititLocalLauncher(TaskLauncher):
    def __init__(
        self,
        points_per_task: int | None,
        seeds_per_task: int,
        progress: bool,
        tasks_at_once: int = 2,
        **params: Any,
    ) -> None:
        engine = SubmititLocalEngine({k: _plain(v) for k, v in params.items()}, SHARED, tasks_at_once)
        super().__init__(engine, points_per_task, seeds_per_task, progress)


class RayLauncher(TaskLauncher):
    def __init__(self, ray: Any, points_per_task: Optional[int], seeds_per_task: int, progress: bool) -> None:  # noqa: UP045
        super().__init__(RayEngine(_plain(ray.init), _plain(ray.remote)), points_per_task, seeds_per_task, progress)
