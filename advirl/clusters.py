"""Cluster engines: tasks as SLURM array jobs or local processes (submitit), or as Ray tasks.
They need the ``cluster`` extra: ``pip install 'advirl[cluster]'``.

* :class:`SlurmEngine` and :class:`SubmititLocalEngine`: submitit's executors, set up with
  hydra-submitit-launcher's settings (``partition``, ``timeout_min``, ``cpus_per_task``,
  ``mem_gb``, ``array_parallelism``, ``additional_parameters``, ``setup``, …). One task is
  one array job; submitit pickles it, with its arguments, into ``submitit_folder``, which
  the compute nodes must see (submitit's one requirement of a shared filesystem). Nothing
  else is shared: the points' runs, artifacts and the sweep's state go through the
  tracking store.
* :class:`RayEngine`: Ray tasks on the cluster that ``ray.init(**init)`` connects to, with
  hydra-ray-launcher's setting names (``ray.init``, ``ray.remote``). ``init.address`` is
  ``auto`` (the cluster this host belongs to), ``host:6379``, or ``ray://host:10001``. It
  needs only ``ray``: hydra-ray-launcher 1.2.2 runs one job a point, and pins
  ``cloudpickle<3`` against joblib 1.6's ``cloudpickle>=3``.

What a task is, and what happens when one dies, is in :mod:`advirl.launching`. Known
pitfalls, each handled here: hydra-ray-launcher injects ``object_store_memory`` into
``ray.init``, which fails against an existing cluster (this engine passes only ``init``,
where it is absent); Ray's dashboard URL as the address silently starts a local Ray
(refused, with the fix); Ray retries a task whose worker died, which would write its
finished points twice (``max_retries: 0``: the points are lost instead, and resuming runs
them); submitit pickles the callable, so it is a plain module function, with no logger or
lock in it.
"""

from __future__ import annotations

import functools
import logging
import os
import subprocess
import time
from collections.abc import Iterator
from typing import Any

from advirl.launching import Cancel, Finished
from advirl.sweep import TaskNotRun
from advirl.tasks import Task, run_task

log = logging.getLogger(__name__)

#: Seconds between two looks at the engine's jobs.
POLL_S = 0.5
#: Seconds a SLURM job that left the queue has to show its result file (as submitit allows).
RESULT_WAIT_S = 15
#: Seconds of ``squeue`` failing (the controller down) after which the jobs without a
#: result file are taken to have ended.
SQUEUE_GIVE_UP_S = 600
CLUSTER_EXTRA = "this launcher needs the cluster extra: pip install 'advirl[cluster]'"


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError(CLUSTER_EXTRA) from None
    return ray


def _run_task(args: tuple[Any, ...], task: Task) -> Any:
    return run_task(task, *args)


class SubmititEngine:
    """Tasks as submitit jobs of one array (``executor``: ``slurm`` or ``local``).

    Args:
        params: the launcher's submitit settings, with ``submitit_folder``; the shared ones
            (:data:`shared`) by name, the executor's own given its prefix (``slurm_partition``).
        shared: the names of the settings every submitit executor takes.
    """

    executor = "abstract"
    many_hosts = True

    def __init__(self, params: dict[str, Any], shared: set[str]) -> None:
        self.params, self.shared = dict(params), shared

    def workers(self) -> int:
        raise NotImplementedError

    def min_tasks(self) -> int:
        return 1

    def _executor(self) -> Any:
        """submitit's executor, set up as hydra-submitit-launcher sets it up."""
        import submitit

        params = dict(self.params)
        folder = params.pop("submitit_folder")
        init = {f"{self.executor}_{k}": params.pop(k) for k in ("max_num_timeout",) if k in params}
        executor = submitit.AutoExecutor(folder=folder, cluster=self.executor, **init)
        executor.update_parameters(**{k if k in self.shared else f"{self.executor}_{k}": v for k, v in params.items()})
        return executor

    def run_tasks(self, tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        executor = self._executor()
        jobs = executor.map_array(functools.partial(_run_task, args), tasks)
        pending = dict(zip((job.job_id for job in jobs), zip(jobs, tasks, strict=True), strict=True))
        cancelled = False
        without_result: dict[str, float] = {}  # an ended job's id → when it was first seen so
        while pending:
            if cancel.is_set() and not cancelled:  # each task writes its runs, then returns what it has
                cancelled = True
                self._cancel([job for job, _ in pending.values()])
            collected = False
            for job_id in self._ended([job for job, _ in pending.values()]):
                job, task = pending[job_id]
                if not self._has_result(job):  # a shared filesystem may show the file late
                    first = without_result.setdefault(job_id, time.monotonic())
                    if time.monotonic() - first < RESULT_WAIT_S:
                        continue
                del pending[job_id]
                collected = True
                try:
                    yield task, self._result(job)
                except Exception as err:  # cancelled, killed, timed out, out of memory
                    yield task, err
            if pending and not collected:
                time.sleep(POLL_S)

    def _cancel(self, jobs: list[Any]) -> None:
        """Cancel the jobs (submitit sends them SIGTERM)."""
        for job in jobs:
            job.cancel(check=False)

    def _ended(self, jobs: list[Any]) -> list[str]:
        """The ids of the jobs that have ended, however they ended."""
        return [job.job_id for job in jobs if job.done()]

    def _has_result(self, job: Any) -> bool:
        """Whether an ended job's result can be read now."""
        return True

    def _result(self, job: Any) -> Any:
        """An ended job's result; raises if it has none."""
        return job.result()


class SlurmEngine(SubmititEngine):
    executor = "slurm"

    def __init__(self, params: dict[str, Any], shared: set[str]) -> None:
        super().__init__(params, shared)
        self._squeue_failing_since: float | None = None

    def workers(self) -> int:
        return int(self.params.get("array_parallelism") or 1)

    def _ended(self, jobs: list[Any]) -> list[str]:
        """A job has ended once it wrote its result or left the queue. submitit asks
        ``sacct``, which fails on clusters without accounting: a cancelled job would then
        look RUNNING for ever. ``squeue`` is always there; it names an array that has left
        the controller's memory (``MinJobAge``) an invalid job id, and while it fails for
        any other reason (the controller busy or down) only the result files count, for
        :data:`SQUEUE_GIVE_UP_S` at most."""
        arrays = ",".join(sorted({job.job_id.split("_")[0] for job in jobs}))
        queued = subprocess.run(
            ["squeue", "--noheader", "--array", "--format=%i", "--jobs", arrays], capture_output=True, text=True
        )
        with_result = [job.job_id for job in jobs if job.paths.result_pickle.exists()]
        if queued.returncode != 0 and "invalid job id" not in queued.stderr.lower():
            now = time.monotonic()
            self._squeue_failing_since = self._squeue_failing_since or now
            if now - self._squeue_failing_since < SQUEUE_GIVE_UP_S:
                return with_result
            log.warning(
                "squeue has failed for %.0f s (%s): taking the jobs without a result to have ended",
                now - self._squeue_failing_since,
                queued.stderr.strip()[-200:],
            )
            return [job.job_id for job in jobs]
        self._squeue_failing_since = None
        listed = set(queued.stdout.split()) if queued.returncode == 0 else set()
        return [job.job_id for job in jobs if job.job_id in with_result or job.job_id not in listed]

    def _has_result(self, job: Any) -> bool:
        return job.paths.result_pickle.exists()

    def _result(self, job: Any) -> Any:
        """The result; submitit's own ``job.result()`` would wait for ``sacct`` to call a
        result-less job ended. A job that left the queue without one (run_tasks waits
        :data:`RESULT_WAIT_S` for the file) raises, with the end of its log."""
        if not job.paths.result_pickle.exists():
            tail = (job.stderr() or "").strip().splitlines()[-3:]
            raise RuntimeError(
                f"SLURM job {job.job_id} left the queue without a result (cancelled, killed, timed out or "
                f"out of memory){': ' + ' / '.join(tail) if tail else ''}"
            )
        return job.result()


class SubmititLocalEngine(SubmititEngine):
    executor = "local"
    many_hosts = False

    def __init__(self, params: dict[str, Any], shared: set[str], tasks_at_once: int = 2) -> None:
        super().__init__(params, shared)
        self.tasks_at_once = tasks_at_once

    def workers(self) -> int:
        return self.tasks_at_once

    def run_tasks(self, tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        # submitit's local executor has no array parallelism: submit in waves.
        for i in range(0, len(tasks), self.tasks_at_once):
            if cancel.is_set():
                for task in tasks[i:]:
                    yield task, TaskNotRun("its task was cancelled before it started")
                return
            yield from super().run_tasks(tasks[i : i + self.tasks_at_once], args, cancel)


class RayEngine:
    """Tasks as Ray tasks, ``ray.remote(**remote)``, on the cluster of ``ray.init(**init)``."""

    many_hosts = True

    def __init__(self, init: dict[str, Any], remote: dict[str, Any]) -> None:
        self.init, self.remote = init, remote
        address = str(self.init.get("address") or "")
        if address.startswith(("http://", "https://")):
            raise ValueError(
                f"hydra.launcher.ray.init.address: {address!r} is a dashboard URL, with which Ray silently runs "
                "locally; use 'auto' on a node of the cluster, 'host:6379', or the client address 'ray://host:10001'"
            )

    def workers(self) -> int:
        ray = self._connect()
        return max(1, int(ray.cluster_resources().get("CPU", 1) // self.remote.get("num_cpus", 1)))

    def min_tasks(self) -> int:
        return 1

    def _connect(self) -> Any:
        """The ``ray`` module, connected to the cluster (saying once what listens where)."""
        ray = _ray()
        if not ray.is_initialized():
            ray.init(**self.init)
            log.warning(ray_exposure(str(self.init.get("address") or "auto")))
        return ray

    def run_tasks(self, tasks: list[Task], args: tuple[Any, ...], cancel: Cancel) -> Iterator[Finished]:
        ray = self._connect()
        remote = ray.remote(**self.remote)(run_task)
        shared = [ray.put(arg) for arg in args]  # once, not once a task
        refs = {remote.remote(task, *shared): task for task in tasks}
        cancelled = False
        while refs:
            if cancel.is_set() and not cancelled:  # a running task gets SIGINT: it writes its run, then returns
                cancelled = True
                for ref in refs:
                    ray.cancel(ref)
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
            for ref in ready:
                task = refs.pop(ref)
                try:
                    yield task, ray.get(ref)
                except ray.exceptions.RayError as err:  # the worker died, or the task was cancelled
                    yield task, err


def ray_exposure(address: str) -> str:
    """What of a Ray cluster listens where, and whether it asks for a token
    (docs/guide/clusters.md, "What Ray exposes")."""
    exposure = (
        f"Ray cluster {address}: its GCS (port 6379 by default), raylets, object managers and workers listen on "
        "every interface of their nodes (Ray has no setting to bind them to one)"
    )
    if os.environ.get("RAY_AUTH_MODE") == "token":
        return exposure + "; token authentication is on (RAY_AUTH_MODE=token)"
    return exposure + (
        "; token authentication is OFF: anyone who reaches those ports can run code on the cluster. Start "
        "it with RAY_AUTH_MODE=token and the same token on every node and here (RAY_AUTH_TOKEN_PATH, or "
        "~/.ray/auth_token from `ray get-auth-token --generate`), or firewall its ports"
    )
