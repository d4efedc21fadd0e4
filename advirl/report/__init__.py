"""Reports of a sweep's runs: one per study, chosen by what the runs hold.

``python -m advirl.report --experiment NAME`` (or the end of a sweep) loads the runs
(:mod:`advirl.report.runs`, the only module that reads MLflow) and hands them to the first
study that applies (:mod:`advirl.report.studies`, asked in order): the learner-aware
attack's, the defences', the black box's, the transfer study's, the scale study's, or else
the thesis claims. Their statistics and formatting are shared in :mod:`advirl.report.stats`.
"""

from __future__ import annotations

from pathlib import Path

from advirl.report.runs import MixedRunsError, load_runs
from advirl.report.studies import studies


def build_report(experiments: list[str], uri: str | list[str], out: Path) -> list[Path]:
    """Write the report of the runs of ``experiments`` at ``uri`` (a store, or several) to
    ``out``; return the paths it wrote.

    Raises:
        MixedRunsError: the runs mix settings the study does not group by, or several
            deployments where the study reports one.
        ValueError: no FINISHED runs.
    """
    out.mkdir(parents=True, exist_ok=True)
    df = load_runs(experiments, uri)
    for study in studies():
        if not study.mixes_deployments and df.deploy.nunique() > 1:
            raise MixedRunsError(
                f"the runs use more than one evaluator.deploy ({sorted(df.deploy.unique())}); report each "
                "deployment from its own tracking.experiment"
            )
        if study.applies(df):
            return study.write(df, out)
    raise AssertionError("the thesis study applies to any runs")
