"""State shared by a multirun's parent process and its joblib workers, kept in the sweep dir.

The parent-run callback writes ``<sweep dir>/.advirl/parent.json`` (the parent run, and
the config hashes already FINISHED in the experiment, so that resuming costs one query
per sweep rather than one per job); every job writes
``jobs/<num>.json`` with its outcome (finished, failed or skipped), which the callback
counts at multirun end. Files, unlike globals, cross process boundaries and survive a
reused loky worker.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

OUTCOMES = ("finished", "failed", "skipped")


class SweepDir:
    def __init__(self, sweep_dir: str | Path):
        self.root = Path(sweep_dir) / ".advirl"

    def write_parent(self, run_id: str, experiment_id: str, uri: str, finished: dict[str, str]) -> None:
        """Record the parent run and the experiment's FINISHED runs by config hash (read once, here)."""
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "parent.json").write_text(
            json.dumps({"run_id": run_id, "experiment_id": experiment_id, "uri": uri, "finished": finished})
        )

    def parent(self) -> dict[str, Any] | None:
        path = self.root / "parent.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def record_job(self, num: int, outcome: str, run_id: str | None, error: str | None = None) -> None:
        assert outcome in OUTCOMES
        jobs = self.root / "jobs"
        jobs.mkdir(parents=True, exist_ok=True)
        (jobs / f"{num}.json").write_text(json.dumps({"outcome": outcome, "run_id": run_id, "error": error}))

    def outcomes(self) -> Counter:
        jobs = self.root / "jobs"
        files = sorted(jobs.glob("*.json")) if jobs.is_dir() else []
        return Counter(json.loads(f.read_text())["outcome"] for f in files)
