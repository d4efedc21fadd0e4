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
callback refuses to start a second one (:func:`live_sweeps`), and closes FAILED a parent
whose launcher is gone.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from advirl.processes import is_running, start_ticks

OUTCOMES = ("finished", "failed", "skipped", "lost")
#: Seconds between two heartbeats of a running sweep's parent run.
HEARTBEAT_S = 60.0
#: A parent run whose heartbeat is older than this, seen from another host, has lost its launcher.
STALE_S = 300.0
#: The parent run's tags that name its launching process.
HOST, PID, STARTED, BEAT = "advirl.launcher.host", "advirl.launcher.pid", "advirl.launcher.started", "advirl.heartbeat"

log = logging.getLogger(__name__)


def launcher_tags() -> dict[str, str]:
    """Tags naming this process as a sweep's launcher, with a first heartbeat."""
    return {
        HOST: socket.gethostname(), PID: str(os.getpid()), STARTED: str(start_ticks()), BEAT: f"{time.time():.0f}"
    }  # fmt: skip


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
    """Renews the parent run's heartbeat tag every :data:`HEARTBEAT_S`, from a daemon thread,
    from :meth:`start` (the sweep's start) to :meth:`stop` (its end, after its report)."""

    def __init__(self, parent: SweepState, every: float = HEARTBEAT_S):
        self.parent, self.every = parent, every
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="advirl-heartbeat", daemon=True)

    def start(self) -> Heartbeat:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _beat(self) -> None:
        from mlflow.tracking import MlflowClient

        from advirl import tracking

        client, run_id = MlflowClient(self.parent.uri), self.parent.run_id
        while not self._stop.wait(self.every):
            try:
                tracking.retry_locked(lambda: client.set_tag(run_id, BEAT, f"{time.time():.0f}"))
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
class JobRecord:
    """One job's outcome as the launcher learnt it."""

    num: int
    outcome: str
    run_id: str | None = None
    error: str | None = None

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

    def record(self, records: Iterable[JobRecord]) -> None:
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

    def records(self) -> list[JobRecord]:
        jobs = self.root / "jobs"
        files = sorted(jobs.glob("*.json")) if jobs.is_dir() else []
        return [JobRecord(**json.loads(f.read_text())) for f in files]

    def outcomes(self) -> Counter:
        return Counter(record.outcome for record in self.records())
