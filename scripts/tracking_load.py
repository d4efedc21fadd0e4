"""Concurrent writers against a tracking store: are runs lost or written twice?

    python scripts/tracking_load.py --uri http://127.0.0.1:5000 [--writers 8] [--runs 400]
    python scripts/tracking_load.py --uri sqlite:///load/mlflow.db --out docs/bench/load_sqlite.json

``--writers`` processes write ``--runs`` runs between them, each with 40 params, 20
metrics and tags, and a ``config.yaml`` artifact: the shape of a sweep point. Each run
goes through advirl's own writer (:class:`advirl.run_store.RunStore`, as a sweep's
workers write: one transaction of plain inserts on SQLite, MLflow's client against a
server; ``--client``: MLflow's client on SQLite too, as a plain MLflow script writes), one
run a call, so that the writers contend as hard as a sweep's can. Then the
experiment is read back: every run must be there once, FINISHED, with its artifact.

Prints (and with ``--out`` writes) JSON: runs written, failed writes, SQLite "database
is locked" retries, runs reported written but not stored FINISHED (lost), runs stored
more than once (duplicated), wall time and runs per second.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import tempfile
import time
import uuid
from collections import Counter
from pathlib import Path
from typing import Any


def _write(uri: str, experiment_id: str, load_id: str, writer: int, runs: int, client: bool) -> dict[str, Any]:
    from advirl import tracking
    from advirl.run_store import RunRecord, RunStore

    tracking.quiet_mlflow()
    out = RunStore(uri)
    out.direct = out.direct and not client
    written, errors = [], []
    scratch = tempfile.TemporaryDirectory(prefix="advirl-load-")  # the store copies each run's artifacts
    for i in range(runs):
        folder = Path(scratch.name, str(i))
        folder.mkdir()
        (folder / "config.yaml").write_text(f"writer: {writer}\nrun: {i}\n")
        now = int(time.time() * 1000)
        record = RunRecord(
            experiment_id,
            f"load-{writer}-{i}",
            now,
            now,
            "FINISHED",
            tags={"load_id": load_id, "point": f"{writer}-{i}"},
            params={f"param_{k}": str(k * i) for k in range(40)},
            metrics={f"metric_{k}": float(k + i) for k in range(20)},
            artifacts=folder,
        )
        try:
            out.write([record])
            written.append(record.tags["point"])
        except Exception as err:  # counted, and the writer goes on
            errors.append(f"{type(err).__name__}: {str(err)[:200]}")
    scratch.cleanup()
    return {"written": written, "errors": errors, "retries": tracking.RETRIES["locked"]}


def run_load(uri: str, writers: int = 8, runs: int = 400, client: bool = False) -> dict[str, Any]:
    """Write ``runs`` runs from ``writers`` processes to ``uri``, then check the store;
    ``client``: through MLflow's client even on SQLite (four transactions a run)."""
    from mlflow.tracking import MlflowClient

    from advirl import tracking

    tracking.quiet_mlflow()
    store = MlflowClient(uri)
    load_id = uuid.uuid4().hex[:12]
    experiment_id = tracking.experiment_id(store, f"load-{load_id}", uri)
    shares = [runs // writers + (w < runs % writers) for w in range(writers)]
    start = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(writers) as pool:
        results = pool.starmap(_write, [(uri, experiment_id, load_id, w, n, client) for w, n in enumerate(shares)])
    wall = time.perf_counter() - start

    stored = tracking.search_all(store, experiment_id)
    points = Counter(run.data.tags.get("point") for run in stored)
    written = {point for r in results for point in r["written"]}
    finished = [run for run in stored if run.info.status == "FINISHED"]
    sample = finished[0] if finished else None
    artifact = sample is not None and any(f.path == "config.yaml" for f in store.list_artifacts(sample.info.run_id))
    return {
        "store": uri.split(":")[0],
        "writer": "client" if client or not uri.startswith("sqlite:") else "advirl (one transaction)",
        "writers": writers,
        "runs": runs,
        "written": len(written),
        "failed_writes": sum(len(r["errors"]) for r in results),
        "errors": sorted({e for r in results for e in r["errors"]})[:5],
        "locked_retries": sum(r["retries"] for r in results),
        "stored": len(stored),
        "finished": len(finished),
        "left_unfinished": len(stored) - len(finished),  # a failed write's partial run
        "lost": len(written - {run.data.tags.get("point") for run in finished}),
        "duplicated": sum(n - 1 for n in points.values() if n > 1),
        "artifact_readable": artifact,
        "wall_s": round(wall, 2),
        "runs_per_s": round(len(written) / wall, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uri", required=True)
    parser.add_argument("--writers", type=int, default=8)
    parser.add_argument("--runs", type=int, default=400)
    parser.add_argument("--client", action="store_true", help="MLflow's client on SQLite too")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    result = run_load(args.uri, args.writers, args.runs, args.client)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
