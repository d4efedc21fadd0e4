"""Reports of a sweep's runs: one per study, chosen by what the runs hold.

``python -m advirl.report --experiment NAME`` (or the end of a sweep) loads the runs
(:mod:`advirl.report.runs`, the only module that reads MLflow) and hands them to the first
study that applies (:mod:`advirl.report.studies`, asked in order): the learner-aware
attack's, the defences', the black box's, the transfer study's, the scale study's, or else
the thesis claims. Their statistics and formatting are shared in :mod:`advirl.report.stats`.

A report is built from any runs: a figure, table or verdict whose baseline the runs lack
(no δ = 0 points, no QCLP, no run without a defence…) is left out, with one line saying
why (:class:`~advirl.report.stats.LeftOut`). It is written to a fresh folder beside ``out``
and its files moved into ``out`` only once all are written, so a report that fails leaves
nothing behind (files of ``out`` it does not write, such as another report's folder, stay).
Every report also checks its clean deployment (:mod:`advirl.report.clean`): per world,
learner and deployment, in how many seeds the policy learned from clean data fails.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from advirl.report import clean
from advirl.report.runs import MixedRunsError, load_runs
from advirl.report.studies import studies

__all__ = ["MixedRunsError", "Report", "build_report", "write_report"]

#: The columns of ``runs.csv``: which runs a report used, and the point each one is.
RUN_COLUMNS = ["run_id", "env", "attacker", "defence", "learner", "deploy", "delta", "epsilon", "seed"]


@dataclass
class Report:
    """What a report wrote (``paths``), which runs it was built from (``runs``, one line),
    its study, and what it left out, one line each, saying why."""

    paths: list[Path]
    runs: str
    study: str
    left_out: list[str] = field(default_factory=list)


def build_report(
    experiments: list[str],
    uri: str | list[str],
    out: Path,
    runs: Collection[str] | None = None,
    parent: str | None = None,
    used: str | None = None,
) -> Report:
    """Write the report of the FINISHED runs of ``experiments`` at ``uri`` (a store, or
    several) to ``out``: all of them, only those whose id is in ``runs`` (a sweep's points,
    those it skipped as FINISHED before included), or only the children of the sweep parent
    run ``parent``; ``used`` says which in the report (a default for each).

    Raises:
        MixedRunsError: the runs mix settings the study does not group by, or several
            deployments where the study reports one.
        ValueError: no FINISHED runs (among ``runs``).
    """
    df = load_runs(experiments, uri, runs, parent)
    named = ", ".join(f"'{e}'" for e in experiments)
    if used is None and runs is not None:
        used = f"{len(df)} points of the {len(runs)} runs asked for, in {named}"
    elif used is None and parent is not None:
        used = f"the {len(df)} points sweep {parent} ran (its parent run's FINISHED children) in {named}"
    elif used is None:
        used = f"all {len(df)} FINISHED points of experiment{'s' if len(experiments) > 1 else ''} {named}"
    return write_report(df, out, used)


def write_report(df: pd.DataFrame, out: Path, used: str) -> Report:
    """Write the report of the runs ``df`` (:func:`~advirl.report.runs.load_runs`) to ``out``,
    once all its files are written; ``used`` says which runs they are."""
    study = next(s for s in studies() if s.applies(df))
    if not study.mixes_deployments and df.deploy.nunique() > 1:
        raise MixedRunsError(
            f"the runs use more than one evaluator.deploy ({sorted(df.deploy.unique())}); report each "
            "deployment from its own tracking.experiment"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    draft = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        left_out: list[str] = []
        paths = study.write(df, draft, left_out)
        checked, clean_lines = clean.write(df, draft, left_out)
        paths += checked
        df[[c for c in RUN_COLUMNS if c in df]].sort_values(RUN_COLUMNS[1:]).to_csv(draft / "runs.csv", index=False)
        lines = [f"# Report: the {study.name} study", "", f"Built from {used} (listed in `runs.csv`).", ""]
        if clean_lines:
            lines += [
                "The clean deployment ([per seed](clean_deployment.md)):",
                "",
                *(f"- {x}" for x in clean_lines),
                "",
            ]
        lines += ["Left out:", "", *(f"- {line}" for line in left_out)] if left_out else ["Nothing was left out."]
        (draft / "README.md").write_text("\n".join(lines) + "\n")
        out.mkdir(exist_ok=True)
        for path in draft.iterdir():
            path.replace(out / path.name)
    finally:
        shutil.rmtree(draft, ignore_errors=True)
    written = [out / p.relative_to(draft) for p in paths]
    return Report([*written, out / "runs.csv", out / "README.md"], used, study.name, left_out)
