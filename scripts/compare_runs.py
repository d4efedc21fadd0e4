"""Compare the points of two tracking stores, metric by metric: are they bit for bit equal?

    python scripts/compare_runs.py BEFORE_URI AFTER_URI --experiment thesis_cliffworld [--experiment ...]

Each point is matched by its params (the config it ran with, less the keys that cannot
change its numbers: ``advirl.tracking.UNHASHED_KEYS``); its latest FINISHED run counts. For
every metric the two stores share, except the ones that measure time, memory or the cache
(:data:`UNTIMED` says which), it prints how many points are bit for bit equal, the largest
absolute difference, and the mean paired difference after − before. Exit status 1 if a
point is in one store only, or any compared metric differs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from advirl.report.runs import UNHASHED_PREFIXES
from advirl.run_store import search_finished
from advirl.tracking import resolve_uri

#: Metrics that measure the machine, not the mathematics: never compared.
UNTIMED = ("time_", "peak_rss_mb", "cache_hit")
TIMED = ("learner_seconds", "attack_solve_time")


def points(uri: str, experiments: list[str]) -> pd.DataFrame:
    """One row per point (its latest FINISHED child run), indexed by its params."""
    runs = search_finished(uri, experiments)
    if runs is None or runs.empty:
        raise SystemExit(f"compare_runs: no FINISHED runs of {experiments} at {uri} (a SQLite store is needed)")
    if "tags.advirl.sweep" in runs:
        runs = runs[runs["tags.advirl.sweep"] != "true"]
    identity = sorted(c for c in runs.columns if c.startswith("params.") and not c.startswith(UNHASHED_PREFIXES))
    runs = runs.sort_values("start_time").drop_duplicates(identity, keep="last")
    metrics = [c for c in runs.columns if c.startswith("metrics.")]
    return runs.set_index(identity)[metrics].rename(columns=lambda c: c.removeprefix("metrics."))


def compared(metric: str) -> bool:
    return not metric.startswith(UNTIMED) and metric not in TIMED


def compare(before: pd.DataFrame, after: pd.DataFrame) -> tuple[pd.DataFrame, int, int]:
    """Per metric: points compared, bit-for-bit equal, largest |difference|, mean difference;
    and how many points only one store holds."""
    common = before.index.intersection(after.index)
    rows = []
    for metric in sorted(m for m in set(before.columns) & set(after.columns) if compared(m)):
        b, a = before.loc[common, metric].to_numpy(float), after.loc[common, metric].to_numpy(float)
        both = ~(np.isnan(a) & np.isnan(b))
        equal = np.array_equal(a[both], b[both]) and bool(np.all(np.isnan(a) == np.isnan(b)))
        diff = a[both] - b[both]
        rows.append(
            {
                "metric": metric,
                "points": int(both.sum()),
                "equal": int(np.sum(a[both] == b[both])),
                "max_abs_diff": float(np.nanmax(np.abs(diff))) if diff.size else 0.0,
                "mean_diff": float(np.nanmean(diff)) if diff.size else 0.0,
                "bit_for_bit": equal,
            }
        )
    return pd.DataFrame(rows), len(before.index.difference(after.index)), len(after.index.difference(before.index))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("before", help="tracking URI of the reference runs (sqlite:///…)")
    parser.add_argument("after", help="tracking URI of the runs to compare with them")
    parser.add_argument("--experiment", action="append", required=True, help="MLflow experiment (repeatable)")
    args = parser.parse_args(argv)
    failed = False
    for experiment in args.experiment:
        before, after = (points(resolve_uri(u, Path.cwd()), [experiment]) for u in (args.before, args.after))
        table, only_before, only_after = compare(before, after)
        equal = bool(table.bit_for_bit.all()) and not (only_before or only_after)
        failed |= not equal
        print(
            f"## {experiment}: {len(before)} points before, {len(after)} after; "
            f"{only_before} only before, {only_after} only after; "
            f"{'every compared metric bit for bit equal' if equal else 'DIFFERENCES'}"
        )
        shown = table if not equal else table[table.metric.str.startswith(("return_", "attack_"))]
        print(shown.to_string(index=False))
        print()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
