"""A sweep's shared state, and its mirror in the sweep dir of the host that launched it.

The tracking store is the sweep's source of truth (DESIGN, Scaling out): the parent-run
callback creates the parent run and reads, once, the config hashes already FINISHED in
the experiment. That :class:`SweepState` travels to the workers inside each task (the
advirl, SLURM and Ray launchers), so a worker on another host needs no shared files;
a resumed point is skipped from it, and every point's run names the parent.

The sweep dir, on the launching host only, mirrors the state for the callback and for
Hydra's own launchers (``hydra/launcher=joblib``), and holds each job's outcome as the
launcher learnt it: ``finished``, ``failed``, ``skipped``, or ``lost`` (its task died, so
its outcome never came back). The callback counts these at multirun end.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

OUTCOMES = ("finished", "failed", "skipped", "lost")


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

    def records(self) -> list[JobRecord]:
        jobs = self.root / "jobs"
        files = sorted(jobs.glob("*.json")) if jobs.is_dir() else []
        return [JobRecord(**json.loads(f.read_text())) for f in files]

    def outcomes(self) -> Counter:
        return Counter(record.outcome for record in self.records())
