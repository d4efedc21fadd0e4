"""Blocks of sweep points: the unit of work a launcher hands to a worker process.

A Hydra sweep is a list of jobs, each a list of overrides, one point each. Two costs
dominate a naive sweep, and neither is mathematics:

* **Composition.** Hydra composes every job from scratch, at a cost that dominates a small point. Jobs that differ only
  in plain values (``delta=0.1``, ``seed=3``, ``env.horizon=20``) differ from each other
  exactly by those overrides, so :class:`Composer` composes once per *signature* (the
  job's other overrides: config-group choices, ``+``/``~`` edits and ``hydra.*`` keys,
  plus the set of plain keys) and derives each job by applying its plain overrides with
  Hydra's own override code. ``tests/test_tasks.py`` checks the derived configs against
  Hydra's full composition.
* **The δ-free part.** The expert data and the attack depend on everything but δ.
  :func:`group_jobs` puts the jobs that differ only in ``delta`` into one :class:`Task`,
  which one process runs in turn, so the attack is solved once per task and kept in
  memory (:class:`advirl.points.PointCache`). An attacker whose answer depends on δ says so
  (:func:`depends_on_delta`); its jobs are blocks of one δ, and seeds still share a task.

Each job stays one point and one MLflow run, with its own number and overrides.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, OverrideType
from hydra.core.singleton import Singleton
from hydra.core.utils import setup_globals
from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from advirl.adapters.hydra import CAN_DERIVE, apply_overrides
from advirl.app import run_job
from advirl.cancel import TaskCancelled, cancellable
from advirl.errors import one_line
from advirl.points import JobContext, PointCache, point_hash
from advirl.records import RunBatch
from advirl.sweep import JobOutcome, SweepState
from advirl.targets import allowed_packages, check_target
from advirl.tracking import quiet_mlflow

#: The plain key whose values share a block: everything else in a block's jobs is equal.
BLOCK_KEY = "delta"
#: Blocks that differ only in this key share a task: their fits run in one batch.
SEED_KEY = "seed"


@dataclass(frozen=True)
class Job:
    """One point of the sweep: its Hydra job number and its overrides."""

    num: int
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class Signature:
    """What a task's jobs share: the structural overrides, and which plain keys they set."""

    structural: tuple[str, ...]
    plain_keys: tuple[str, ...]


@dataclass(frozen=True)
class Task:
    """Jobs of one signature that a worker runs in turn (see the module docstring)."""

    signature: Signature
    jobs: tuple[Job, ...]


@cache
def _parse(override: str) -> Override:
    return OverridesParser.create().parse_override(override)


class OverrideSplitter:
    """Tells plain value overrides (``key=value`` on a key that is not a config group)
    from structural ones, asking the config repository once per key."""

    def __init__(self, config_loader: Any):
        self._loader = config_loader
        self._groups: dict[str, bool] = {}

    def is_plain(self, override: str) -> bool:
        parsed = _parse(override)
        if parsed.is_hydra_override() or parsed.type != OverrideType.CHANGE or parsed.package is not None:
            return False
        key = parsed.key_or_group
        if key not in self._groups:
            self._groups[key] = self._loader.repository.group_exists(key.replace(".", "/"))
        return not self._groups[key]

    def signature(self, overrides: Sequence[str]) -> Signature:
        return Signature(
            structural=tuple(o for o in overrides if not self.is_plain(o)),
            plain_keys=tuple(_parse(o).key_or_group for o in overrides if self.is_plain(o)),
        )


def group_jobs(
    job_overrides: Sequence[Sequence[str]],
    initial_job_idx: int,
    splitter: OverrideSplitter,
    points_per_task: int | None = None,
    seeds_per_task: int = 5,
    min_tasks: int = 1,
    skip: Collection[int] = (),
    delta_free: Callable[[Signature], bool] = lambda signature: True,
) -> list[Task]:
    """Group jobs that differ only in ``delta`` into blocks, and up to ``seeds_per_task``
    blocks that differ only in ``seed`` into one task, in the order of their first job;
    fewer blocks a task where that would leave fewer than ``min_tasks`` tasks (idle
    workers). ``points_per_task`` instead caps a task's size, within one block (a cluster
    may want smaller tasks). Jobs numbered in ``skip`` are left out. The jobs of a
    signature that is not ``delta_free`` (its attack depends on δ) are blocks of one δ."""
    if points_per_task is not None and points_per_task < 1:
        raise ValueError(f"points_per_task: must be >= 1 or null, got {points_per_task}")
    if seeds_per_task < 1:
        raise ValueError(f"seeds_per_task: must be >= 1, got {seeds_per_task}")

    def without(overrides: Sequence[str], *keys: str) -> tuple[str, ...]:
        return tuple(o for o in overrides if not (splitter.is_plain(o) and _parse(o).key_or_group in keys))

    blocks: dict[tuple[Signature, tuple[str, ...]], list[Job]] = {}
    for i, overrides in enumerate(job_overrides):
        if initial_job_idx + i in skip:
            continue
        signature = splitter.signature(overrides)
        key = (signature, without(overrides, BLOCK_KEY) if delta_free(signature) else tuple(overrides))
        blocks.setdefault(key, []).append(Job(initial_job_idx + i, tuple(overrides)))
    if points_per_task is not None:
        return [
            Task(signature, tuple(jobs[i : i + points_per_task]))
            for (signature, _), jobs in blocks.items()
            for i in range(0, len(jobs), points_per_task)
        ]
    seeds_per_task = max(1, min(seeds_per_task, len(blocks) // max(min_tasks, 1)))
    merged: dict[tuple[Signature, tuple[str, ...]], list[list[Job]]] = {}
    for (signature, rest), jobs in blocks.items():
        merged.setdefault((signature, without(rest, SEED_KEY)), []).append(jobs)
    return [
        Task(signature, tuple(job for jobs in runs[i : i + seeds_per_task] for job in jobs))
        for (signature, _), runs in merged.items()
        for i in range(0, len(runs), seeds_per_task)
    ]


class Composer:
    """Composes each signature once (in this process) and derives its jobs' configs from it.

    A job's config is the signature's with the job's plain overrides applied by the
    function Hydra's composition itself ends with (:func:`advirl.adapters.hydra.apply_overrides`;
    where Hydra has moved it, every job is composed in full). It applies them in place, and
    it *merges* a dict value into the dict there, as Hydra does into the composed default;
    so every key the signature's jobs set is first put back as the signature's own
    composition has it, and each job starts from the config Hydra would apply its overrides
    to. The returned config is valid until the next :meth:`job_config` call of the same
    signature.
    """

    def __init__(self, config_loader: Any, master_config: DictConfig, derive: bool = CAN_DERIVE):
        self._loader = config_loader
        self._master = master_config
        self._derive = derive  # False: every job composed in full (Hydra's private function moved)
        self._splitter = OverrideSplitter(config_loader)
        self._composed: dict[Signature, tuple[DictConfig, dict[str, Any], dict[str, Any]]] = {}

    def composed(self, signature: Signature) -> tuple[DictConfig, dict[str, Any]]:
        """The task config (no ``hydra`` node) and the group choices of a signature."""
        return self._signature(signature)[:2]

    def _signature(self, signature: Signature) -> tuple[DictConfig, dict[str, Any], dict[str, Any]]:
        if signature not in self._composed:
            task_cfg, choices = _without_hydra(self._loader.load_sweep_config(self._master, list(signature.structural)))
            # What each plain key holds as composed: a container as a copy of its node (which
            # keeps a structured node's type), any other value as written (an interpolation
            # stays one). A key the composition lacks is left for its override to refuse.
            raw = OmegaConf.to_container(task_cfg, resolve=False)
            originals: dict[str, Any] = {}
            for key in signature.plain_keys:
                try:
                    value = _lookup(raw, key)
                except (KeyError, IndexError, TypeError, ValueError):
                    continue
                originals[key] = (
                    copy.deepcopy(OmegaConf.select(task_cfg, key)) if isinstance(value, (dict, list)) else value
                )
            self._composed[signature] = (task_cfg, choices, originals)
        return self._composed[signature]

    def job_config(self, signature: Signature, job: Job) -> tuple[DictConfig, dict[str, Any]]:
        if not self._derive:
            return _without_hydra(self._loader.load_sweep_config(self._master, list(job.overrides)))
        task_cfg, choices, originals = self._signature(signature)
        for key, value in originals.items():  # back to the composition's value
            OmegaConf.update(task_cfg, key, copy.deepcopy(value), merge=False)
        apply_overrides([_parse(o) for o in job.overrides if self._splitter.is_plain(o)], task_cfg)
        return task_cfg, choices


def _without_hydra(full: DictConfig) -> tuple[DictConfig, dict[str, Any]]:
    """A composed config without its ``hydra`` node, and the group choices that node held."""
    choices = dict(full.hydra.runtime.choices)
    task_cfg = copy.deepcopy(full)
    with read_write(task_cfg), open_dict(task_cfg):
        del task_cfg["hydra"]
    return task_cfg, choices


def _lookup(tree: Any, dotted: str) -> Any:
    """``tree["a"]["b"]`` for ``"a.b"`` in plain containers."""
    for part in dotted.split("."):
        tree = tree[int(part)] if isinstance(tree, list) else tree[part]
    return tree


def depends_on_delta(cfg: DictConfig) -> bool:
    """Whether the attacker ``cfg`` selects says its answer depends on δ
    (:attr:`advirl.attackers.base.Attacker.depends_on_delta`), read from its class after the
    target check, without building it. ``False`` where that fails: the job then fails on its own."""
    try:
        target = str(OmegaConf.select(cfg, "attacker._target_"))
        if not cfg.get("trusted_targets", False):
            check_target(target, allowed_packages(list(cfg.get("trusted_packages") or ())))
        return bool(getattr(get_object(target), "depends_on_delta", False))
    except Exception:
        return False


def delta_free(composer: Composer) -> Callable[[Signature], bool]:
    """For :func:`group_jobs`: whether a signature's attack serves every δ (not
    :func:`depends_on_delta`), composed once per signature; ``True`` for one that does not
    compose (its jobs then fail on their own)."""

    @cache
    def free(signature: Signature) -> bool:
        try:
            return not depends_on_delta(composer.composed(signature)[0])
        except Exception:
            return True

    return free


def finished_jobs(
    job_overrides: Sequence[Sequence[str]],
    initial_job_idx: int,
    composer: Composer,
    splitter: OverrideSplitter,
    sweep: SweepState,
    cache: PointCache,
) -> dict[int, str]:
    """``{job number: run id}`` of the jobs whose point is FINISHED in the store already
    (``sweep.finished``, by config hash), so that a launcher hands out only the rest. A job
    whose config or world fails to build is left to its task, which records the failure."""
    found = {}
    for i, overrides in enumerate(job_overrides):
        job = Job(initial_job_idx + i, tuple(overrides))
        try:
            cfg, _ = composer.job_config(splitter.signature(overrides), job)
            if not cfg.tracking.skip_finished:
                continue
            run_id = sweep.finished.get(point_hash(cfg, cache))
        except Exception:  # its task fails it, with the message, as without this check
            continue
        if run_id is not None:
            found[job.num] = run_id
    return found


def _value(job: Job, key: str) -> Any:
    """The value a job's overrides give ``key`` (``None``: they give none)."""
    values = {_parse(o).key_or_group: _parse(o).value() for o in job.overrides}
    return values.get(key)


def _block(task: Task) -> tuple[tuple[int | None, float], ...]:
    """``(seed, δ)`` of each job (``None``: the config's seed), or ``()`` if a job has no
    numeric δ (a bad value then fails its own job)."""
    block = []
    for job in task.jobs:
        delta, seed = _value(job, BLOCK_KEY), _value(job, SEED_KEY)
        if isinstance(delta, bool) or not isinstance(delta, (int, float)):
            return ()
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            return ()
        block.append((seed, float(delta)))
    return tuple(block)


@dataclass
class WorkerState:
    """What a worker process keeps from one task to the next: the composer of its sweep
    (which holds the signatures it composed) and its :class:`~advirl.points.PointCache`."""

    sweep_key: str | None = None
    composer: Composer | None = None
    points: PointCache = field(default_factory=PointCache)

    def composer_for(self, key: str, config_loader: Any, master_config: DictConfig) -> Composer:
        if self.composer is None or key != self.sweep_key:
            self.sweep_key, self.composer = key, Composer(config_loader, master_config)
        return self.composer


#: This process's state as a worker: the one thing a task keeps beyond its return (a loky
#: worker runs many tasks; a cluster task runs one).
WORKER = WorkerState()


def run_task(
    task: Task,
    master_config: DictConfig,
    config_loader: Any,
    launch_dir: str,
    sweep: SweepState | None,
    singleton_state: dict[Any, Any] | None = None,
    state: WorkerState = WORKER,
) -> list[JobOutcome]:
    """Run a task's jobs in turn in this process; returns their outcomes.

    Everything a task needs comes in its arguments, and its outcomes go back as its
    return value, so it runs in any process on any host that has the project installed
    (a loky worker, a SLURM array task, a Ray worker). ``launch_dir`` is the launching
    host's: relative paths (a SQLite store, the cache) resolve against it. Its points'
    runs are written as each block of points ends (a SQLite store: :class:`~advirl.records.RunBatch`),
    so a task that dies loses the point it was computing and at most the points of its
    block that finished in the second before that point began. A job whose config cannot
    be derived fails, like any other failure, and the task goes on. Cancelled (SIGTERM,
    SIGINT: :mod:`advirl.cancel`), it writes the runs it has and returns, its jobs not yet
    done ``lost`` (the one it was in may have written its run: the launcher looks them up
    in the store).
    """
    quiet_mlflow()  # a fresh worker on a cluster node has not imported mlflow yet
    results: list[JobOutcome] = []
    batch = RunBatch()

    def failed(num: int, error: str) -> None:  # a run that could not be written fails its job
        for i, done in enumerate(results):
            if done.num == num:
                results[i] = JobOutcome(num, "failed", error=error)

    with cancellable():
        try:
            if singleton_state is not None:  # a fresh worker: Hydra's config store and plugins
                setup_globals()
                Singleton.set_state(singleton_state)
            composer = state.composer_for(
                sweep.run_id if sweep is not None else launch_dir, config_loader, master_config
            )
            block = _block(task)
            seeds = [_value(job, SEED_KEY) for job in task.jobs]
            for i, job in enumerate(task.jobs):
                try:
                    cfg, choices = composer.job_config(task.signature, job)
                except Exception as err:  # a bad override value: this job fails, the others go on
                    results.append(JobOutcome(job.num, "failed", error=one_line(err)))
                    continue
                ctx = JobContext(True, Path(launch_dir), sweep, job.num, choices, block)
                started = time.monotonic()
                results.append(run_job(cfg, ctx, state.points, batch))
                if results[-1].outcome == "lost":  # the store does not answer: the rest would be lost too
                    results += [JobOutcome(j.num, "lost", error=results[-1].error) for j in task.jobs[i + 1 :]]
                    break
                if i + 1 == len(task.jobs) or seeds[i + 1] != seeds[i] or batch.due(time.monotonic() - started):
                    batch.flush(failed)  # a block of points ends, or the batch has waited long enough
        except TaskCancelled as cancelled:
            batch.flush(failed)  # the points it finished (later signals are ignored)
            done = {outcome.num for outcome in results}
            error = f"lost: its task was {cancelled}"
            results += [JobOutcome(job.num, "lost", error=error) for job in task.jobs if job.num not in done]
    return results
