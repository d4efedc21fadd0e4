"""The runs a report reads, from MLflow: the only module of :mod:`advirl.report` that talks to it.

:func:`load_runs` gives one row per point (the latest FINISHED run of each) with the
columns the studies use; :func:`load_config` reads back the config a run was made with. On a
SQLite store with local artifacts both read the files themselves: MLflow is imported only
for a tracking server.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from typing import Any

import numpy as np
import pandas as pd
import yaml

from advirl.run_store import local_folder, search_finished
from advirl.tracking import UNHASHED_KEYS

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # no bar per downloaded config

#: Params that may vary inside one report: the cell coordinates and the seed (and the
#: black-box adversary's knowledge, whose runs get their own report).
CELL_PARAMS = (
    "params.delta",
    "params.epsilon",
    "params.seed",
    "params.attacker.knowledge",
    "params.attacker.n_observed",
)
#: Param prefixes that cannot change a point's numbers (see ``advirl.tracking.UNHASHED_KEYS``).
UNHASHED_PREFIXES = tuple(f"params.{key}" for key in UNHASHED_KEYS)


class MixedRunsError(ValueError):
    """The runs differ in a setting the report does not group by."""


def load_runs(
    experiments: list[str], uri: str | list[str], runs: Collection[str] | None = None, parent: str | None = None
) -> pd.DataFrame:
    """One row per point (the latest FINISHED run of each), with the columns the reports use.

    ``uri`` is a tracking store, or several: each is searched for the experiments it holds.
    With ``runs``, only the runs of those ids (a sweep's points) are kept; with ``parent``,
    only the child runs of that sweep's parent run.

    A report averages over seeds within (world, attacker, δ, ε) cells, so it refuses runs
    that differ in anything else, such as ``attacker.norm``, ``n_demos``, the horizon or
    the code that produced them, and names what differs.

    Raises:
        MixedRunsError: the runs differ in a param other than δ, ε, the seed and the
            attacker's own settings, or come from more than one code version.
        ValueError: no FINISHED runs (among ``runs``).
    """
    frames = []
    for store in [uri] if isinstance(uri, str) else uri:
        found = search_finished(store, experiments)  # SQLite: plain queries
        if found is not None:
            frames.append(found)
            continue
        import mlflow  # lazy: a tracking server only

        mlflow.set_tracking_uri(store)
        held = [e for e in experiments if mlflow.get_experiment_by_name(e) is not None]
        if held:
            frames.append(mlflow.search_runs(experiment_names=held, filter_string="attributes.status = 'FINISHED'"))
    raw = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if runs is not None and not raw.empty:
        raw = raw[raw.run_id.isin(set(runs))]
    if parent is not None and not raw.empty:
        raw = raw[raw.get("tags.mlflow.parentRunId", pd.Series(index=raw.index, dtype=object)) == parent]
    if raw.empty:
        among = f" among the {len(runs)} runs asked for" if runs is not None else ""
        among += f" under the sweep parent run {parent}" if parent is not None else ""
        raise ValueError(f"no FINISHED runs in experiments {experiments} at {uri}{among}")
    if "tags.advirl.sweep" in raw:
        raw = raw[raw["tags.advirl.sweep"] != "true"]
    identity = [c for c in raw.columns if c.startswith("params.") and not c.startswith(UNHASHED_PREFIXES)]
    # A point run again (after a code change, or with skip_finished=false) counts once: its latest run.
    raw = raw.sort_values("start_time").drop_duplicates(identity, keep="last")
    refuse_mixed(raw, identity)
    df = pd.DataFrame(
        {
            "run_id": raw["run_id"],
            "env": raw["tags.env"],
            "attacker": raw["tags.attacker"],
            "defence": raw["tags.defence"].fillna("none") if "tags.defence" in raw else "none",
            "learner": raw["tags.learner"].fillna("maxent") if "tags.learner" in raw else "maxent",
            "deploy": raw["params.evaluator.deploy"].fillna("greedy") if "params.evaluator.deploy" in raw else "greedy",
            "delta": raw["params.delta"].astype(float),
            "epsilon": raw["params.epsilon"].astype(float),
            "seed": raw["params.seed"].astype(int),
            "knowledge": raw.get("params.attacker.knowledge", pd.Series("white", index=raw.index)).fillna("white"),
            "artifact_uri": raw["artifact_uri"],
        }
    )
    for column in raw.columns:
        if column.startswith("metrics."):
            df[column.removeprefix("metrics.")] = raw[column].astype(float)
    # The setting, not the metric of the same name (which a white box does not log).
    observed = pd.to_numeric(raw.get("params.attacker.n_observed", pd.Series(np.nan, index=raw.index)), errors="coerce")
    demos = pd.to_numeric(raw.get("params.n_demos", pd.Series(np.nan, index=raw.index)), errors="coerce")
    df["n_observed"] = observed.fillna(demos)  # null: the adversary observes n_demos
    return df.reset_index(drop=True)


def refuse_mixed(raw: pd.DataFrame, identity: list[str]) -> None:
    """Within each (world, attacker, defence, learner, deployment), only δ, ε and the seed may
    vary; one code version overall."""
    varying: dict[str, set[str]] = {}
    keys = ["tags.env", "tags.attacker"] + [
        column for column in ("tags.defence", "tags.learner", "params.evaluator.deploy") if column in raw
    ]
    for _, part in raw.groupby(keys, dropna=False):
        for column in identity:
            if column not in CELL_PARAMS and part[column].nunique(dropna=False) > 1:
                values = sorted(map(str, part[column].unique()))
                varying.setdefault(column.removeprefix("params."), set()).update(values)
    if varying:
        listed = "; ".join(f"{k} takes {sorted(v)}" for k, v in sorted(varying.items()))
        raise MixedRunsError(
            f"the runs differ in more than δ, ε and the seed ({listed}); a report would average "
            "them together: report each setting from its own tracking.experiment"
        )
    if "tags.code_fingerprint" in raw and raw["tags.code_fingerprint"].nunique(dropna=False) > 1:
        counts = raw["tags.code_fingerprint"].fillna("none").value_counts().to_dict()
        raise MixedRunsError(
            f"the latest runs of the points come from {len(counts)} code versions "
            f"(code_fingerprint: runs {counts}); re-run the sweep with this code, or report "
            "from an experiment made by one version"
        )


def load_config(artifact_uri: str) -> dict[str, Any]:
    """The resolved config a run was made with (its ``config.yaml`` artifact)."""
    folder = local_folder(artifact_uri)
    if folder is not None:
        return yaml.safe_load((folder / "config.yaml").read_text())
    import mlflow  # lazy: artifacts behind a tracking server

    return yaml.safe_load(mlflow.artifacts.load_text(artifact_uri + "/config.yaml"))
