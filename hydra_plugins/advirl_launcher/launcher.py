"""``hydra/launcher=advirl`` (the default): tasks of points on local loky worker processes
(:mod:`.base` says what a task is).

Each worker is a loky executor of one process, so a worker that dies (SIGKILL, the OOM
killer, ``os._exit``) takes down only itself: its task is the one it was running, that
task's finished points are in the store (:func:`.base.outcomes` counts them), a fresh
worker takes the slot, and the tasks not yet started run as if nothing had happened.
(One shared pool cannot tell which task a dead worker held, and loky then stops every
worker of it.) Each worker composes every signature once and derives its jobs from it
(:class:`advirl.tasks.Composer`), and keeps the δ-free parts it computed for its next
tasks. With ``n_jobs=1`` the tasks run in the launching process, as joblib runs one job.

Settings: ``n_jobs`` (worker processes), ``seeds_per_task`` (how many blocks of all δ of
one δ-free key, differing only in the seed, a task holds: their learner fits run in one
batch; 5 by default, fewer where a sweep would then have under two tasks a worker; 1 for
a task per block), ``points_per_task`` (null; else tasks of at most this many points,
within one block), ``progress`` (the progress display and summary).
"""

# No `from __future__ import annotations`: Hydra loads plugins outside sys.modules, where
# dataclasses cannot resolve string annotations.
import contextlib
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Optional

from hydra.core.config_store import ConfigStore

from hydra_plugins.advirl_launcher.base import Cancel, Finished, TaskLauncher, TaskNotRun

#: Seconds the workers have to stop after a cancel (each writes the run it is writing).
CANCEL_GRACE_S = 10.0
#: Seconds between two looks at the cancel flag while tasks run.
POLL_S = 0.5
#: Thread-pool sizes a worker is started with, as joblib's loky backend sets them.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS", "NUMEXPR_NUM_THREADS")  # fmt: skip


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

    def run_tasks(self, tasks: list[Any], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        if self.workers() == 1:
            yield from _in_this_process(tasks, args, cancel)
        else:
            yield from _on_workers(tasks, args, cancel, min(self.workers(), len(tasks)))


def _in_this_process(tasks: list[Any], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
    from advirl import cancel as cancelling
    from advirl.tasks import run_task

    for task in tasks:
        if cancel.is_set():
            yield task, TaskNotRun("its task was cancelled before it started")
            continue
        yield task, run_task(task, *args)
        if (signum := cancelling.last_signal()) is not None:  # the task took the signal itself
            cancel.set(signum)


#: Modules every task imports: a worker started ahead imports them while the launcher sets up.
TASK_MODULES = ("advirl.tasks", "advirl.app", "advirl.experiment", "advirl.attackers", "advirl.learners")
#: Workers started ahead of the sweep by :func:`start_workers`, for the launcher to take.
_STARTED: list[Any] = []


def _executor(n_workers: int) -> Any:
    """A loky executor of one worker process, with the thread-pool sizes joblib gives its workers."""
    from advirl.adapters.loky import loky

    env = {var: os.environ.get(var, str(max(loky().cpu_count() // n_workers, 1))) for var in THREAD_VARS}
    return loky().ProcessPoolExecutor(max_workers=1, env=env)


def _import_task_modules() -> None:
    import importlib

    from advirl.tracking import quiet_mlflow

    quiet_mlflow()
    for module in TASK_MODULES:
        importlib.import_module(module)


def start_workers(config: Any) -> None:
    """Start the workers of a sweep that ``hydra/launcher=advirl`` will run, and have them
    import what a task needs (~2 s), while the launching process creates the parent run.
    Called by the multirun-start callback; the launcher takes them (else they exit with it)."""
    from omegaconf import OmegaConf

    launcher = OmegaConf.select(config, "hydra.launcher", default=None)
    if launcher is None or launcher.get("_target_") != AdvirlLauncherConf._target_ or _STARTED:
        return
    n_jobs = launcher.get("n_jobs", 2)
    workers = n_jobs if isinstance(n_jobs, int) and n_jobs > 0 else os.cpu_count() or 1
    if workers > 1:
        _STARTED.extend(_executor(workers) for _ in range(workers))
        for executor in _STARTED:
            executor.submit(_import_task_modules)


def _on_workers(tasks: list[Any], args: tuple[Any, ...], cancel: Cancel, n_workers: int) -> Iterator[Finished]:
    from advirl.adapters.loky import loky
    from advirl.tasks import run_task

    pool = loky()

    queue = deque(tasks)
    executors: list[Any] = [None] * n_workers
    for slot in range(min(n_workers, len(_STARTED))):
        executors[slot] = _STARTED.pop()
    while _STARTED:  # more started than this sweep has tasks for
        _STARTED.pop().shutdown(wait=False, kill_workers=True)
    running: dict[Any, tuple[int, Any]] = {}

    def start(slot: int) -> None:
        if executors[slot] is None:
            executors[slot] = _executor(n_workers)
        task = queue.popleft()
        running[executors[slot].submit(run_task, task, *args)] = (slot, task)

    deadline = None
    try:
        for slot in range(min(n_workers, len(queue))):
            if not cancel.is_set():
                start(slot)
        while running or queue:
            if cancel.is_set() and deadline is None:
                deadline = time.monotonic() + CANCEL_GRACE_S
                for worker in multiprocessing.active_children():  # each writes its runs, then returns
                    if worker.pid is not None:
                        with contextlib.suppress(ProcessLookupError):
                            os.kill(worker.pid, signal.SIGTERM)
                while queue:
                    yield queue.popleft(), TaskNotRun("its task was cancelled before it started")
            if not running:
                continue
            done, _ = pool.wait(list(running), timeout=POLL_S, return_when=pool.FIRST_COMPLETED)
            for future in done:
                slot, task = running.pop(future)
                try:
                    yield task, future.result()
                except pool.BrokenProcessPool as err:  # the worker died: a fresh one takes its slot
                    executors[slot].shutdown(wait=False, kill_workers=True)
                    executors[slot] = None
                    yield task, err
                except Exception as err:
                    yield task, err
                if queue and not cancel.is_set():
                    start(slot)
            if deadline is not None and time.monotonic() > deadline:
                late = list(running.values())
                running.clear()
                for slot, _ in late:  # killed before their points are looked up in the store
                    executors[slot].shutdown(wait=False, kill_workers=True)
                    executors[slot] = None
                for _, task in late:
                    yield task, TimeoutError(f"its worker did not stop within {CANCEL_GRACE_S:.0f} s of the cancel")
    finally:
        # The workers are idle, or beyond help: killing them (and removing loky's temporary
        # folder) takes milliseconds, where a graceful shutdown at interpreter exit takes
        # ~0.5 s, each worker tearing its modules down.
        for executor in executors:
            if executor is not None:
                executor.shutdown(wait=False, kill_workers=True)


ConfigStore.instance().store(group="hydra/launcher", name="advirl", node=AdvirlLauncherConf, provider="advirl")
