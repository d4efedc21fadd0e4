"""Every report builds from any subset of stages, from real runs: a figure or verdict whose
baseline the runs lack is left out with one line saying why, a report that fails leaves no
folder behind, and an end-of-sweep report covers its own sweep's points."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from advirl.report import write_report
from advirl.report.runs import load_runs
from tests.shared import shared
from tests.test_app import advirl

pytestmark = pytest.mark.slow

#: Tasks in the launching process: the subject is the reports, not the workers.
FAST = ["n_demos=30", "evaluator.n_eval=10", "figures=false", "tracking.experiment=subsets", "hydra.launcher.n_jobs=1"]


def _sweep(cwd, *overrides: str) -> subprocess.CompletedProcess:
    return advirl(cwd, "--multirun", *FAST, *overrides)


@shared
def store(tmp_path_factory):
    """72 MaxEnt points (three attackers, two defences, δ ∈ {0, 0.1, 0.5}, ε ∈ {1, 5}, two
    seeds) and 12 projection points, in one experiment."""
    cwd = tmp_path_factory.mktemp("subsets")
    _sweep(cwd, "attacker=qclp,random,none", "defence=none,trimmed_mean", "delta=0,0.1,0.5", "epsilon=1,5", "seed=0,1")
    _sweep(cwd, "attacker=qclp,random", "learner=projection", "delta=0,0.1,0.5", "epsilon=5", "seed=0,1")
    return cwd, f"sqlite:///{cwd / 'mlruns' / 'mlflow.db'}"


@shared
def runs(store):
    return load_runs(["subsets"], store[1])


# (attackers, defences, learners, δ, ε, seeds): each a subset of the stored runs.
SUBSETS = [
    (["random"], ["trimmed_mean"], ["maxent"], [0.1, 0.5], [1, 5], [0, 1]),  # the sweep: no QCLP, no baseline
    (["none"], ["none"], ["maxent"], [0, 0.1, 0.5], [1, 5], [0, 1]),  # clean data only
    (["qclp"], ["none"], ["maxent"], [0.1], [5], [0]),  # one point
    (["qclp", "random"], ["none"], ["maxent"], [0.1, 0.5], [1, 5], [0, 1]),  # no δ = 0 reference
    (["qclp", "random"], ["none"], ["maxent"], [0, 0.1, 0.5], [1, 5], [0, 1]),  # a thesis grid
    (["qclp"], ["none", "trimmed_mean"], ["maxent"], [0.1, 0.5], [5], [0, 1]),  # defences without δ = 0
    (["qclp", "random", "none"], ["trimmed_mean"], ["maxent"], [0, 0.5], [1], [1]),
    (["none", "random"], ["none", "trimmed_mean"], ["maxent"], [0, 0.1, 0.5], [1, 5], [0, 1]),  # defences, no QCLP
    (["qclp", "random", "none"], ["none", "trimmed_mean"], ["maxent"], [0, 0.1, 0.5], [1, 5], [0, 1]),
    (["qclp", "random"], ["none"], ["maxent", "projection"], [0, 0.1, 0.5], [5], [0, 1]),  # transfer
    (["random"], ["none"], ["maxent", "projection"], [0.5], [5], [0]),  # transfer, no clean, no QCLP
    (["qclp", "random"], ["none"], ["maxent", "projection"], [0.1, 0.5], [5], [0, 1]),  # transfer, no clean
    (["qclp"], ["none"], ["projection"], [0, 0.1], [5], [0, 1]),
]


@pytest.mark.parametrize("subset", SUBSETS, ids=lambda s: "-".join("+".join(map(str, part)) for part in s))
def test_a_report_builds_from_any_subset_and_says_what_it_left_out(runs, tmp_path, subset):
    attackers, defences, learners, deltas, epsilons, seeds = subset
    part = runs[
        runs.attacker.isin(attackers)
        & runs.defence.isin(defences)
        & runs.learner.isin(learners)
        & runs.delta.isin(deltas)
        & runs.epsilon.isin(epsilons)
        & runs.seed.isin(seeds)
    ]
    assert len(part) == len(attackers) * len(defences) * len(learners) * len(deltas) * len(epsilons) * len(seeds)
    out = tmp_path / "report"
    report = write_report(part.reset_index(drop=True), out, f"{len(part)} test runs")
    assert report.paths and all(path.is_file() for path in report.paths)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in report.paths)
    readme = (out / "README.md").read_text()
    assert f"Built from {len(part)} test runs" in readme
    assert all(line in readme for line in report.left_out)
    listed = pd.read_csv(out / "runs.csv")
    assert sorted(listed.run_id) == sorted(part.run_id)
    if "qclp" not in attackers and report.study == "thesis":
        assert any(line.startswith("fig5_6_heatmaps_") and "attacker=qclp" in line for line in report.left_out)
    if report.study == "transfer" and 0 not in deltas:  # no clean return to drop from
        assert any(
            line.startswith("the transfer tables and figures: needs runs with delta=0.0") for line in report.left_out
        )
    if report.study == "thesis" and 0 not in deltas:
        assert "expert-only" in (out / "claims.md").read_text()  # the table says so; no verdict needs it


def test_defence_verdicts_without_undefended_runs_are_left_out(runs, tmp_path):
    # Two defences, neither `none`: a second defence's runs made from the first's, relabelled.
    defended = runs[(runs.defence == "trimmed_mean") & (runs.learner == "maxent")]
    part = pd.concat([defended, defended.assign(defence="median_of_means")], ignore_index=True)
    report = write_report(part, tmp_path / "report", "test runs")
    assert report.study == "defences"
    assert any(line.startswith("the verdicts") and "defence=none" in line for line in report.left_out)
    assert "helps (" not in (tmp_path / "report" / "defences.md").read_text()


def test_a_report_that_fails_leaves_no_folder_behind(runs, tmp_path, monkeypatch):
    from advirl.report.studies import thesis

    def broken(*args):
        raise RuntimeError("a figure that cannot be drawn")

    monkeypatch.setattr(thesis, "write_claims", broken)
    part = runs[(runs.defence == "none") & (runs.learner == "maxent")].reset_index(drop=True)
    with pytest.raises(RuntimeError, match="cannot be drawn"):
        write_report(part, tmp_path / "report", "test runs")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "kept.md").write_text("another report's")  # a file it does not write
    with pytest.raises(RuntimeError):
        write_report(part, tmp_path / "report", "test runs")
    assert [p.name for p in (tmp_path / "report").iterdir()] == ["kept.md"]
    assert [p.name for p in tmp_path.iterdir()] == ["report"]


def test_the_cli_reports_one_sweep_or_the_whole_experiment(store, tmp_path):
    uri = store[1]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("subsets").experiment_id
    (second, _) = (r.info.run_id for r in client.search_runs([experiment], "tags.advirl.sweep = 'true'"))
    command = [sys.executable, "-m", "advirl.report", "--experiment", "subsets", "--tracking-uri", uri]
    one = subprocess.run([*command, "--out", str(tmp_path / "one"), "--sweep", second], capture_output=True, text=True)
    assert one.returncode == 0, one.stderr
    assert f"the 12 points sweep {second} ran" in one.stderr and "(thesis study)" in one.stderr
    assert len(pd.read_csv(tmp_path / "one" / "runs.csv")) == 12
    every = subprocess.run([*command, "--out", str(tmp_path / "all")], capture_output=True, text=True)
    assert every.returncode == 0, every.stderr
    assert "all 84 FINISHED points of experiment 'subsets'" in every.stderr
    assert len(pd.read_csv(tmp_path / "all" / "runs.csv")) == 84
    none = subprocess.run([*command, "--out", str(tmp_path / "x"), "--sweep", "0" * 32], capture_output=True, text=True)
    assert none.returncode == 1 and "no FINISHED runs" in none.stderr and not (tmp_path / "x").exists()


def test_an_end_of_sweep_report_covers_its_own_points_not_the_experiments(store):
    uri = store[1]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("subsets").experiment_id
    parents = client.search_runs([experiment], "tags.advirl.sweep = 'true'", order_by=["attributes.start_time"])
    first, second = parents
    assert "report_error" not in first.data.tags and "report_error" not in second.data.tags
    # The first sweep holds several defences: the defences study; the second, one learner
    # and one defence, is the thesis study's, though the experiment holds defended runs.
    for parent, study, points in ((first, "defences", 72), (second, "thesis", 12)):
        folder = client.download_artifacts(parent.info.run_id, "report")
        readme = Path(folder, "README.md").read_text()
        assert f"the {study} study" in readme and f"the {points} points of sweep {parent.info.run_id}" in readme
        assert len(pd.read_csv(f"{folder}/runs.csv")) == points


def test_a_report_of_a_resumed_sweep_counts_the_points_it_skipped(store):
    cwd = store[0]
    done = _sweep(cwd, "attacker=qclp,random", "learner=projection", "delta=0,0.1,0.5", "epsilon=5", "seed=0,1,2")
    said = done.stdout + done.stderr
    assert "the 18 points of sweep" in said and "(12 of them FINISHED before it)" in said, said[-2000:]
