"""The local engine of ``hydra/launcher=advirl`` (the default): tasks on loky worker processes.

Each worker is a loky executor of one process, so a worker that dies (SIGKILL, the OOM
killer, ``os._exit``) takes down only itself: its task is the one it was running, that
task's finished points are in the store (:func:`advirl.sweep.task_outcomes` counts them), a
fresh worker takes the slot, and the tasks not yet started run as if nothing had happened.
(One shared pool cannot tell which task a dead worker held, and loky then stops every
worker of it.) Each worker composes every signature once and derives its jobs from it
(:class:`advirl.tasks.Composer`), and keeps the δ-free parts it computed for its next
tasks (:data:`advirl.tasks.WORKER`). With one worker the tasks run in the launching
process, as joblib runs one job.

The sweep's callback starts the workers ahead (:func:`start_workers`), so that their
imports overlap the parent run's creation; the engine then takes them.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

from omegaconf import DictConfig, OmegaConf

from advirl import cancel as cancelling
from advirl.adapters import loky as loky_adapter
from advirl.launching import Cancel, Finished
from advirl.sweep import TaskNotRun
from advirl.tasks import Task, run_task
from advirl.tracking import quiet_mlflow

#: The ``_target_`` of ``hydra/launcher=advirl`` (its plugin's config names it from here).
LOCAL_LAUNCHER = "hydra_plugins.advirl_launcher.launcher.AdvirlLauncher"
#: Seconds the workers have to stop after a cancel (each writes the run it is writing).
CANCEL_GRACE_S = 10.0
#: Seconds between two looks at the cancel flag while tasks run.
POLL_S = 0.5
#: Thread-pool sizes a worker is started with, as joblib's loky backend sets them.
THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMBA_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
#: Modules every task imports: a worker started ahead imports them while the launcher sets up.
TASK_MODULES = ("advirl.tasks", "advirl.app", "advirl.experiment", "advirl.attackers", "advirl.learners")
#: Workers started ahead of the sweep by :func:`start_workers`, for the engine to take.
STARTED: list[Any] = []


def executor(n_workers: int) -> Any:
    """A loky executor of one worker process, with the thread-pool sizes joblib gives its workers."""
    env = {var: os.environ.get(var, str(max(loky_adapter.loky().cpu_count() // n_workers, 1))) for var in THREAD_VARS}
    return loky_adapter.loky().ProcessPoolExecutor(max_workers=1, env=env)


def import_task_modules() -> None:
    quiet_mlflow()
    for module in TASK_MODULES:
        importlib.import_module(module)


def start_workers(config: DictConfig) -> None:
    """Start the workers of a sweep that ``hydra/launcher=advirl`` will run, and have them
    import what a task needs, while the launching process creates the parent run. Called
    by the multirun-start callback; the engine takes them (else they exit with it)."""
    launcher = OmegaConf.select(config, "hydra.launcher", default=None)
    if launcher is None or launcher.get("_target_") != LOCAL_LAUNCHER or STARTED:
        return
    n_jobs = launcher.get("n_jobs", 2)
    workers = n_jobs if isinstance(n_jobs, int) and n_jobs > 0 else os.cpu_count() or 1
    if workers > 1:
        STARTED.extend(executor(workers) for _ in range(workers))
        for started in STARTED:
            started.submit(import_task_modules)


def stop_workers() -> None:
    """Stop the workers started ahead that no engine took (a sweep that could not start)."""
    while STARTED:
        STARTED.pop().shutdown(wait=False, kill_workers=True)


class LocalEngine:
    """Tasks on ``n_jobs`` loky worker processes (``-1``: one a CPU)."""

    many_hosts = False

    def __init__(self, n_jobs: int = 2) -> None:
        if n_jobs == 0 or n_jobs < -1:
            raise ValueError(f"hydra.launcher.n_jobs: must be a positive number of workers or -1, got {n_jobs}")
        self.n_jobs = n_jobs

    def workers(self) -> int:
        return self.n_jobs if self.n_jobs > 0 else os.cpu_count() or 1

    def min_tasks(self) -> int:
        # At least two tasks a worker, so that a small sweep still keeps every worker busy.
        return 2 * self.workers()

    def run_tasks(self, tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        if self.workers() == 1:
            yield from _in_this_process(tasks, args, cancel)
        else:
            yield from _on_workers(tasks, args, cancel, min(self.workers(), len(tasks)))


def _in_this_process(tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
    for task in tasks:
        if cancel.is_set():
            yield task, TaskNotRun("its task was cancelled before it started")
            continue
        yield task, run_task(task, *args)
        if (signum := cancelling.last_signal()) is not None:  # the task took the signal itself
            cancel.set(signum)


def _on_workers(tasks: list[Task], args: tuple[Any, ...], cancel: Cancel, n_workers: int) -> Iterator[Finished]:
    pool = loky_adapter.loky()
    queue = deque(tasks)
    executors: list[Any] = [None] * n_workers
    for slot in range(min(n_workers, len(STARTED))):
        executors[slot] = STARTED.pop()
    stop_workers()  # more were started than this sweep has tasks for
    running: dict[Any, tuple[int, Task]] = {}

    def start(slot: int) -> None:
        if executors[slot] is None:
            executors[slot] = executor(n_workers)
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
        # folder) takes milliseconds, where a graceful shutdown at interpreter exit makes
        # each worker tear its modules down.
        for started in executors:
            if started is not None:
                started.shutdown(wait=False, kill_workers=True)
