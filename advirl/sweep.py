"""A sweep's shared state, and its mirror in the sweep dir of the host that launched it.

The tracking store is the sweep's source of truth (DESIGN, Scaling out): the parent-run
callback creates the parent run and reads, once, the config hashes already FINISHED in
the experiment. That :class:`SweepState` travels to the workers inside each task (the
advirl, SLURM and Ray launchers), so a worker on another host needs no shared files;
a resumed point is skipped from it, and every point's run names the parent.

The sweep dir, on the launching host only, mirrors the state for the callback and for
Hydra's own launchers (``hydra/launcher=joblib``), and holds each job's outcome as the
launcher learnt it: ``finished``, ``failed``, ``skipped``, or ``lost`` (its task died or
was cancelled before the point's run was written). The callback counts these at
multirun end.

**One sweep an experiment at a time.** The parent run names the launching process
(host, PID and start time) and carries a heartbeat, renewed every :data:`HEARTBEAT_S`
while the sweep runs (:class:`Heartbeat`). A sweep is *live* while its launcher runs:
on its own host, while that process exists; seen from another host, while its heartbeat
is younger than :data:`STALE_S`. Each sweep reads the FINISHED points once, at its start,
so two live sweeps into one experiment would both run the points they share: the
callback refuses to start a second one (:func:`advirl.callbacks.refuse_if_running`), and
closes FAILED a parent whose launcher is gone.

**A task that dies** (a killed worker, a cancelled SLURM job) or is cancelled does not hand
back every outcome: :func:`task_outcomes` looks its points up in the store, so the points
it finished count as finished, and only the rest are ``lost`` (a run it left RUNNING, on a
tracking server, is closed FAILED). :func:`exit_status` turns the counts into the
process's exit status.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from advirl import tracking
from advirl.errors import StoreUnreachableError, one_line
from advirl.processes import is_running, start_ticks
from advirl.run_store import RunStore

OUTCOMES = ("finished", "failed", "skipped", "lost")
#: Seconds between two heartbeats of a running sweep's parent run.
HEARTBEAT_S = 60.0
#: Seconds between two looks at whether a sweep's tracking server answers.
PROBE_S = 5.0
#: A parent run whose heartbeat is older than this, seen from another host, has lost its launcher.
STALE_S = 300.0
#: The parent run's tags that name its launching process.
HOST, PID, STARTED, BEAT = "advirl.launcher.host", "advirl.launcher.pid", "advirl.launcher.started", "advirl.heartbeat"

log = logging.getLogger(__name__)


def launcher_tags() -> dict[str, str]:
    """Tags naming this process as a sweep's launcher, with a first heartbeat."""
    return {HOST: socket.gethostname(), PID: str(os.getpid()), STARTED: str(start_ticks()), BEAT: f"{time.time():.0f}"}


def launcher_alive(tags: Mapping[str, str], now: float | None = None) -> bool:
    """Whether the launcher a parent run's tags name is still running (module docstring)."""
    if HOST not in tags:  # a parent from before these tags (advirl < 0.2 wrote none): gone
        return False
    if tags[HOST] == socket.gethostname():
        started = tags.get(STARTED)
        return is_running(int(tags[PID]), int(started) if started and started != "None" else None)
    beat = float(tags.get(BEAT, 0) or 0)
    return (now if now is not None else time.time()) - beat < STALE_S


class Heartbeat:
    """From a daemon thread, between :meth:`start` (the sweep's start) and :meth:`stop` (its end,
    after its report): renews the parent run's heartbeat tag every :data:`HEARTBEAT_S`, and
    asks a tracking server whether it answers every :data:`PROBE_S`, saying in one line when
    it stops answering and when it answers again (the points' writes then retry for up to
    ``outage`` seconds: :func:`advirl.tracking.retry_unreachable`)."""

    def __init__(self, parent: SweepState, outage: float, every: float = HEARTBEAT_S, probe: float = PROBE_S):
        self.parent, self.outage, self.every, self.probe = parent, outage, every, probe
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="advirl-heartbeat", daemon=True)

    def start(self) -> Heartbeat:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _beat(self) -> None:
        uri, run_id = self.parent.uri, self.parent.run_id
        store = RunStore(uri, outage=0)  # this thread's own connection; one try a beat
        beaten, down = time.monotonic(), None
        while not self._stop.wait(self.probe):
            now = time.monotonic()
            answers = tracking.answers(uri)
            if not answers and down is None:
                down = now
                print(
                    f"advirl: the tracking store at {uri} does not answer; the sweep goes on, its points "
                    f"retrying their writes for up to {self.outage:g} s (tracking.outage)",
                    file=sys.stderr,
                    flush=True,
                )
            elif answers and down is not None:
                print(
                    f"advirl: the tracking store at {uri} answers again, after {now - down:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
                down = None
            if answers and now - beaten >= self.every:
                try:
                    store.set_tags(run_id, {BEAT: f"{time.time():.0f}"})
                    beaten = now
                except Exception as err:  # a store that hiccups: the next beat tries again
                    log.debug("heartbeat of run %s failed: %s", run_id, err)


@dataclass(frozen=True)
class SweepState:
    """The parent run of a sweep, its store, and the experiment's FINISHED runs by config hash."""

    run_id: str
    experiment_id: str
    uri: str
    finished: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class JobOutcome:
    """How a job ended (one of :data:`OUTCOMES`), as its task or the launcher learnt it: its
    run, ``return_deployed`` (finished jobs) and the error (failed and lost ones)."""

    num: int
    outcome: str
    run_id: str | None = None
    error: str | None = None
    value: float | None = None

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome: one of {OUTCOMES}, got {self.outcome!r}")


class SweepDir:
    def __init__(self, sweep_dir: str | Path):
        self.root = Path(sweep_dir) / ".advirl"

    def write_parent(self, state: SweepState) -> None:
        """Start the mirror of a new sweep (a sweep dir used again loses the last one's records)."""
        if self.root.is_dir():
            shutil.rmtree(self.root / "jobs", ignore_errors=True)
            (self.root / "cancelled").unlink(missing_ok=True)
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "parent.json").write_text(json.dumps(asdict(state) | {"finished": dict(state.finished)}))

    def parent(self) -> SweepState | None:
        path = self.root / "parent.json"
        return SweepState(**json.loads(path.read_text())) if path.is_file() else None

    def record(self, records: Iterable[JobOutcome]) -> None:
        """Write each job's outcome, one file a job: jobs of Hydra's own launchers write
        their own, from their worker processes, so no file is shared between writers."""
        jobs = self.root / "jobs"
        jobs.mkdir(parents=True, exist_ok=True)
        for record in records:
            (jobs / f"{record.num}.json").write_text(json.dumps(asdict(record)))

    def write_cancelled(self, signum: int) -> None:
        """Note that a signal cancelled the sweep (the callback then ends its parent FAILED)."""
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "cancelled").write_text(str(signum))

    def cancelled(self) -> int | None:
        """The signal that cancelled the sweep, if one did."""
        path = self.root / "cancelled"
        return int(path.read_text()) if path.is_file() else None

    def records(self) -> list[JobOutcome]:
        jobs = self.root / "jobs"
        files = sorted(jobs.glob("*.json")) if jobs.is_dir() else []
        return [JobOutcome(**json.loads(f.read_text())) for f in files]

    def outcomes(self) -> Counter:
        return Counter(record.outcome for record in self.records())


class TaskNotRun(Exception):
    """A task the engine never started (the sweep was cancelled first)."""


#: How a sweep ended, for the process's exit status (docs/guide/errors.md, "Exit status"): 0
#: every point finished or was skipped, 3 some failed, 4 some were lost (their task died),
#: 128 + the signal when it was cancelled. 1 is any error before or outside the points (a
#: config error, a launcher that cannot start), as Hydra exits.
EXIT_FAILED, EXIT_LOST = 3, 4


#: A sweep's parent run's name holds at most this many characters of what it sweeps.
NAME_CHARS = 90
#: Override values that make a key swept (Hydra's sweep syntax), besides a comma list.
SWEEPS = ("range(", "choice(", "interval(", "glob(")


def sweep_name(overrides: Sequence[str], started: str) -> str:
    """A sweep's parent run's name: what it sweeps and the experiment it runs, then when it
    started (``sweep delta=0,0.5 seed=range(4) at 07-31-02``)."""

    def swept(override: str) -> bool:
        key, _, value = override.partition("=")
        return "," in value or value.startswith(SWEEPS) or key.lstrip("+") == "experiment"

    what = " ".join(o.lstrip("+") for o in overrides if swept(o))
    if len(what) > NAME_CHARS:
        what = what[: NAME_CHARS - 1] + "…"
    return f"sweep {what} at {started}" if what else f"sweep at {started}"


def count_metrics(counts: Counter) -> dict[str, int]:
    """A sweep's parent's metrics: how many of its points ended each way, and in all."""
    return {f"n_{k}": counts.get(k, 0) for k in OUTCOMES} | {"n_jobs": sum(counts.values())}


def exit_status(counts: Counter, cancelled: int | None) -> int:
    if cancelled is not None:
        return 128 + cancelled
    return EXIT_LOST if counts.get("lost") else EXIT_FAILED if counts.get("failed") else 0


def task_outcomes(
    nums: Sequence[int], results: list[JobOutcome] | BaseException, parent: SweepState | None, outage: float
) -> list[JobOutcome]:
    """The outcomes of a task's jobs ``nums``, from what it returned (or the error that lost
    it). Jobs it did not account for (it died, was cancelled, or could not reach the store)
    are looked up in the store, tried for up to ``outage`` seconds: a run it wrote is its
    outcome, a run left RUNNING is closed FAILED, and a job without a run is lost (and so is
    any job while the store does not answer)."""
    if isinstance(results, TaskNotRun):
        found = {num: JobOutcome(num, "lost", error=f"lost: {results}") for num in nums}
    elif isinstance(results, BaseException):
        message = f"lost: its task died ({one_line(results)})"
        found = {num: JobOutcome(num, "lost", error=message) for num in nums}
    else:
        found = {outcome.num: outcome for outcome in results}
    lost = [num for num, outcome in found.items() if outcome.outcome == "lost"]
    if lost:
        log.warning("%d of a task's %d points not accounted for: %s", len(lost), len(found), found[lost[0]].error)
    if lost and parent is not None:
        store = RunStore(parent.uri, outage)
        try:
            written = store.job_runs(parent.run_id, parent.experiment_id, lost)
            for num, (run_id, status) in written.items():
                if status in ("FINISHED", "FAILED"):
                    outcome = "finished" if status == "FINISHED" else "failed"
                    error = None if status == "FINISHED" else "see its run's error tag"
                    found[num] = JobOutcome(num, outcome, run_id, error)
                else:  # only the client's writes leave one RUNNING
                    store.close_failed(run_id, f"{found[num].error or 'lost'}; the run was left unfinished")
                    found[num] = JobOutcome(num, "lost", run_id, found[num].error)
        except StoreUnreachableError as err:  # they stay lost: a re-run looks again
            log.warning("the lost points could not be looked up: %s", err)
    return list(found.values())
