"""The smoke preset end to end, then the report script; the report's numbers match the runs."""

import re
import subprocess
import sys
from pathlib import Path

import mlflow
import pandas as pd
import pytest

from tests.test_app import advirl, runs

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "report.py"


@pytest.mark.slow
def test_smoke_sweep_then_report(tmp_path):
    advirl(tmp_path, "--multirun", "+experiment=smoke", "figures=false")
    children = [r for r in runs(tmp_path, "smoke") if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 16 and all(r.info.status == "FINISHED" for r in children)

    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--experiment", "smoke", "--out", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    expected = ["cells.csv", "claims.md", "fig5_1_worlds.png"] + [
        f"fig_return_vs_{x}_{env}_{m}.png" for x in ("delta", "epsilon") for env in ("cliffworld", "fourrooms")
        for m in ("return_deployed", "return_relearned")] + [
        f"fig5_6_heatmaps_{m}.png" for m in ("return_deployed", "return_relearned")]
    for name in expected:
        assert (out / name).stat().st_size > 0, name

    # Recompute a cell and the expert-only reference straight from search_runs.
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}")
    df = mlflow.search_runs(experiment_names=["smoke"], filter_string="tags.env = 'cliffworld'")
    cell = df[(df["tags.attacker"] == "qclp") & (df["params.delta"] == "0.25") & (df["params.epsilon"] == "5.0")]
    cells = pd.read_csv(out / "cells.csv")
    row = cells[(cells.env == "cliffworld") & (cells.attacker == "qclp") & (cells.delta == 0.25) & (cells.epsilon == 5.0)]
    assert row["return_deployed_mean"].item() == pytest.approx(cell["metrics.return_deployed"].mean())
    clean = df[df["params.delta"] == "0.0"].drop_duplicates("params.seed")["metrics.return_relearned"].mean()
    claims = (out / "claims.md").read_text()
    reported = re.search(r"\| cliffworld \| [-\d.]+ \| ([-\d.]+) \|", claims).group(1)
    assert float(reported) == pytest.approx(clean, abs=5e-4)

    # The parent run of the sweep carries the same report.
    parent = next(r for r in runs(tmp_path, "smoke") if r.data.tags.get("advirl.sweep") == "true")
    logged = {a.path for a in mlflow.MlflowClient().list_artifacts(parent.info.run_id, "report")}
    assert "report/claims.md" in logged and "report/fig5_6_heatmaps_return_deployed.png" in logged
