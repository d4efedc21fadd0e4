"""The smoke preset end to end, then the report command; the report's numbers match the runs."""

import re
import subprocess
import sys

import mlflow
import numpy as np
import pandas as pd
import pytest

from tests.test_app import advirl, runs

#: The report command, as a user runs it.
REPORT = [sys.executable, "-m", "advirl.report"]


@pytest.mark.slow
def test_smoke_sweep_then_report(tmp_path):
    advirl(tmp_path, "--multirun", "+experiment=smoke", "figures=false", "hydra.launcher.n_jobs=1")
    children = [r for r in runs(tmp_path, "smoke") if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 16 and all(r.info.status == "FINISHED" for r in children)

    out = tmp_path / "report"
    proc = subprocess.run(
        [*REPORT, "--experiment", "smoke", "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    expected = (
        ["cells.csv", "claims.md", "fig5_1_worlds.png"]
        + [
            f"fig_return_vs_{x}_{env}_{m}.png"
            for x in ("delta", "epsilon")
            for env in ("cliffworld", "fourrooms")
            for m in ("return_deployed", "return_relearned")
        ]
        + [f"fig5_6_heatmaps_{m}.png" for m in ("return_deployed", "return_relearned")]
    )
    for name in expected:
        assert (out / name).stat().st_size > 0, name

    # Recompute a cell and the expert-only reference straight from search_runs.
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}")
    df = mlflow.search_runs(experiment_names=["smoke"], filter_string="tags.env = 'cliffworld'")
    cell = df[(df["tags.attacker"] == "qclp") & (df["params.delta"] == "0.25") & (df["params.epsilon"] == "5.0")]
    cells = pd.read_csv(out / "cells.csv")
    row = cells[
        (cells.env == "cliffworld") & (cells.attacker == "qclp") & (cells.delta == 0.25) & (cells.epsilon == 5.0)
    ]
    assert row["return_deployed_mean"].item() == pytest.approx(cell["metrics.return_deployed"].mean())
    clean = df[df["params.delta"] == "0.0"].drop_duplicates("params.seed")["metrics.return_relearned"].mean()
    claims = (out / "claims.md").read_text()
    reported = re.search(r"\| cliffworld \| [-\d.]+ \| ([-\d.]+) \|", claims).group(1)
    assert float(reported) == pytest.approx(clean, abs=5e-4)

    # The clean deployment's check: one row per world and seed at δ = 0, its returns the runs'.
    checked = pd.read_csv(out / "clean_deployment.csv")
    zero = df[df["params.delta"] == "0.0"].drop_duplicates("params.seed")
    assert sorted(checked[checked.env == "cliffworld"].seed) == sorted(zero["params.seed"].astype(int))
    merged = checked[checked.env == "cliffworld"].merge(zero.assign(seed=zero["params.seed"].astype(int)), on="seed")
    np.testing.assert_allclose(merged.return_deployed, merged["metrics.return_deployed"])
    assert "the clean deployment fails in" in (out / "README.md").read_text()

    # The parent run of the sweep carries the same report.
    parent = next(r for r in runs(tmp_path, "smoke") if r.data.tags.get("advirl.sweep") == "true")
    logged = {a.path for a in mlflow.MlflowClient().list_artifacts(parent.info.run_id, "report")}
    assert "report/claims.md" in logged and "report/fig5_6_heatmaps_return_deployed.png" in logged


def _runs_frame(rows):
    """A per-run frame in the shape ``load_runs`` returns, from (env, attacker, δ, ε, seed, return) rows."""
    df = pd.DataFrame(rows, columns=["env", "attacker", "delta", "epsilon", "seed", "return_deployed"])
    return df.assign(return_relearned=df.return_deployed)


def test_interval_is_the_student_t_interval():
    from scipy import stats

    from advirl.report.stats import interval

    values = np.array([1.0, 2.0, 4.0, 7.0])
    mean, low, high, n = interval(values)
    expected = stats.t.interval(0.95, len(values) - 1, loc=values.mean(), scale=stats.sem(values))
    assert (mean, n) == (3.5, 4) and (low, high) == pytest.approx(expected)
    assert np.isnan(interval(np.array([1.0]))[1])


def test_cells_are_compared_paired_by_seed():
    from advirl.report.studies.thesis import paired_table

    # Seeds differ a lot (shared expert data), random beats malicious by exactly 1 in every seed:
    # unpaired, the two cells overlap; paired, the difference is certain.
    rows = []
    for seed, base in enumerate([0.0, 10.0, -10.0, 5.0]):
        rows += [
            ("w", "qclp", 0.0, 1.0, seed, base + 3),
            ("w", "random", 0.0, 1.0, seed, base + 3),
            ("w", "qclp", 0.1, 1.0, seed, base),
            ("w", "random", 0.1, 1.0, seed, base + 1),
        ]
    table = paired_table(_runs_frame(rows))
    row = table[(table.metric == "return_deployed")].iloc[0]
    assert (row.delta, row.seeds) == (0.1, 4)
    assert row.random_minus_malicious == pytest.approx(1.0) and row.low == pytest.approx(1.0)
    assert row.high == pytest.approx(1.0)


def _store_with(tmp_path, runs_params, code=None):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("e", artifact_location=(tmp_path / "art").as_uri())
    for i, params in enumerate(runs_params):
        run = client.create_run(
            experiment,
            start_time=1000 + i,
            tags={
                "env": "w",
                "attacker": params.pop("attacker", "qclp"),
                "config_hash": str(i),
                "code_fingerprint": (code or ["c"] * len(runs_params))[i],
            },
        )
        for key, value in params.items():
            client.log_param(run.info.run_id, key, value)
        client.log_metric(run.info.run_id, "return_deployed", float(i))
        client.set_terminated(run.info.run_id)
    return uri


def _point(seed, **extra):
    return {"delta": "0.1", "epsilon": "1.0", "seed": str(seed), "n_demos": "1000", "tracking.uri": "x", **extra}


def test_report_refuses_runs_that_differ_in_an_unreported_setting(tmp_path):
    from advirl.report.runs import MixedRunsError, load_runs

    uri = _store_with(tmp_path, [_point(0, **{"attacker.norm": "2"}), _point(1, **{"attacker.norm": "inf"})])
    with pytest.raises(MixedRunsError, match=r"attacker.norm takes \['2', 'inf'\]"):
        load_runs(["e"], uri)


def test_report_keeps_the_latest_run_of_a_point_and_one_code_version(tmp_path):
    from advirl.report.runs import MixedRunsError, load_runs

    # Seed 0 ran twice (old code, then new); seed 1 only with the new code: one row each.
    uri = _store_with(tmp_path / "a", [_point(0), _point(0), _point(1)], code=["old", "new", "new"])
    df = load_runs(["e"], uri)
    assert sorted(df.seed) == [0, 1] and sorted(df.return_deployed) == [1.0, 2.0]
    # A point whose only run is from another version makes the report refuse.
    uri = _store_with(tmp_path / "b", [_point(0), _point(1)], code=["old", "new"])
    with pytest.raises(MixedRunsError, match="2 code versions"):
        load_runs(["e"], uri)


def _defence_frame(effect):
    """Runs of one world: ``effect(attacker, defence, delta)`` is added to a seed's base
    return, which varies a lot between seeds (the paired comparison must remove it)."""
    rows = []
    for seed, base in enumerate([0.0, 30.0, -20.0, 10.0, 5.0]):
        for attacker in ("qclp", "qclp_tau1", "random"):
            for defence in ("none", "good", "tiny"):
                for delta in (0.0, 0.1, 0.25):
                    value = base + effect(attacker, defence, delta)
                    rows.append(
                        dict(
                            env="w",
                            attacker=attacker,
                            defence=defence,
                            delta=delta,
                            epsilon=1.0,
                            seed=seed,
                            return_deployed=value,
                            return_relearned=value,
                            return_optimal=100.0,
                            return_uniform=0.0,
                            defence_clean_cost=effect(attacker, defence, 0.0) - effect(attacker, "none", 0.0),
                        )
                    )
    return pd.DataFrame(rows)


def test_defence_gains_are_paired_by_seed_and_verdicts_need_a_real_effect():
    from advirl.report.studies.defences import breaks, gains, verdict

    def effect(attacker, defence, delta):
        harm = -40 * delta
        if defence == "good":  # undoes the QCLP's harm, not the adaptive attacker's
            return harm * (1.0 if attacker == "qclp_tau1" else 0.0)
        if defence == "tiny":  # a certain but negligible gain: 0.1% of the span
            return harm + 0.1
        return harm

    df = _defence_frame(effect)
    table = gains(df)
    good = table[(table.metric == "return_deployed") & (table.defence == "good") & (table.attacker == "qclp")]
    at = good[good.delta == 0.25].iloc[0]
    assert (at.gain, at.gain_low, at.gain_high, at.seeds) == pytest.approx((10.0, 10.0, 10.0, 5))
    cells = table[(table.metric == "return_deployed") & (table.delta > 0)]
    assert verdict(cells[(cells.defence == "good") & (cells.attacker == "qclp")]).startswith("helps (2/2)")
    assert verdict(cells[(cells.defence == "tiny") & (cells.attacker == "qclp")]).startswith("no clear effect")
    # With "good" on, the adaptive attacker's return is 4 and 10 below the QCLP's: it breaks it.
    assert breaks(df, "w", "return_deployed", "good", "qclp_tau1")
    assert not breaks(df, "w", "return_deployed", "tiny", "qclp_tau1")


def sweep_and_report(tmp_path, preset, *overrides, points):
    """Run a small ``+experiment=preset`` sweep; return its ``points`` FINISHED child runs
    and the folder of the report its parent run got."""
    advirl(
        tmp_path, "--multirun", f"+experiment={preset}", *overrides, "evaluator.n_eval=10", "hydra.launcher.n_jobs=1"
    )
    children = [r for r in runs(tmp_path, preset) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == points and all(r.info.status == "FINISHED" for r in children)
    (report,) = tmp_path.glob("mlruns/sweeps/*/*/report")
    return children, report


@pytest.mark.slow
def test_defence_sweep_reports_paired_gains_from_its_runs(tmp_path):
    # A small version of +experiment=defences_cliffworld; its parent run gets the defence report.
    children, report = sweep_and_report(
        tmp_path,
        "defences_cliffworld",
        "seed=0,1",
        "delta=0,0.25",
        "epsilon=5",
        "attacker=qclp,split",
        "defence=none,likelihood_filter",
        "n_demos=100",
        points=16,
    )
    for name in ["defences.csv", "defences.md", "fig_defences_cliffworld_return_deployed.png"]:
        assert (report / name).stat().st_size > 0, name

    def value(run, defence):
        return next(
            r.data.metrics["return_deployed"]
            for r in children
            if r.data.tags["defence"] == defence
            and r.data.params["seed"] == run.data.params["seed"]
            and r.data.tags["attacker"] == "qclp"
            and r.data.params["delta"] == "0.25"
        )

    filtered = [
        r
        for r in children
        if r.data.tags["defence"] == "likelihood_filter"
        and r.data.tags["attacker"] == "qclp"
        and r.data.params["delta"] == "0.25"
    ]
    expected = np.mean([value(r, "likelihood_filter") - value(r, "none") for r in filtered])
    table = pd.read_csv(report / "defences.csv")
    row = table[
        (table.metric == "return_deployed")
        & (table.defence == "likelihood_filter")
        & (table.attacker == "qclp")
        & (table.delta == 0.25)
    ]
    assert row.gain.item() == pytest.approx(expected) and row.seeds.item() == 2
    assert "## Verdicts" in (report / "defences.md").read_text()


def _scale_frame(drop_by_size):
    """Open grids whose malicious return falls by ``drop_by_size[N]·span`` (plus a seed's
    noise) below the seed's clean return at every δ > 0, random data by half as much."""
    rng = np.random.default_rng(0)
    rows = []
    for size, drop in drop_by_size.items():
        for seed in range(5):
            clean = -10.0 + rng.normal()
            for delta in (0.0, 0.1, 0.25):
                for attacker, share in (("qclp", 1.0), ("random", 0.5)):
                    fall = 0.0 if delta == 0 else share * drop * 20.0 + 0.01 * rng.normal()
                    rows.append((f"open_grid{size}", attacker, delta, 5.0, seed, clean - fall))
    return _runs_frame(rows).assign(return_optimal=0.0, return_uniform=-20.0)


@pytest.mark.parametrize(
    "drops, verdict",
    [
        ({16: 0.5, 32: 0.3, 64: 0.1}, "holds"),
        ({16: 0.1, 32: 0.3, 64: 0.5}, "does not hold"),
        ({16: 0.5, 32: 0.1, 64: 0.3}, "partly"),
    ],
)
def test_scale_claim_reads_the_normalised_drop_across_sizes(tmp_path, drops, verdict):
    from advirl.report.stats import world_stats
    from advirl.report.studies.scale import figure_scale, grid_sizes, scale_claims

    df = _scale_frame(drops)
    assert grid_sizes(df) == {"open_grid16": 16, "open_grid32": 32, "open_grid64": 64}
    assert grid_sizes(df[df.env == "open_grid16"]) == {} and grid_sizes(df.assign(env="fourrooms")) == {}
    world = world_stats(df)
    claims = scale_claims(df, world)
    assert [c.verdict for c in claims] == [verdict, verdict]
    for size, drop in drops.items():  # the drop is recovered on the span's scale
        mean = float(re.search(rf"N = {size} ([-\d.]+)", claims[0].numbers).group(1))
        assert mean == pytest.approx(drop, abs=0.005)
    assert figure_scale(df, world, tmp_path).stat().st_size > 0


def test_report_on_a_store_that_does_not_exist_says_so_and_creates_nothing(tmp_path):
    db = tmp_path / "mlruns" / "mlflow.db"
    db.parent.mkdir()
    proc = subprocess.run(
        [*REPORT, "--experiment", "thesis_cliffworld", "--tracking-uri", f"sqlite:///{db}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1 and "no FINISHED runs in experiments ['thesis_cliffworld']" in proc.stderr
    assert "Traceback" not in proc.stderr and not db.exists()


def test_the_clean_deployment_check_counts_the_seeds_short_of_the_expert(tmp_path):
    from advirl.report import clean

    # Span 100 (optimal 0, uniform −100), expert −10: a seed fails below −15, by > 5% of the span.
    deployed = {0: -10.0, 1: -14.9, 2: -15.1, 3: -50.0}
    rows = [
        dict(
            env="fourrooms",
            learner="maxent",
            deploy="greedy",
            defence="none",
            attacker=attacker,
            delta=delta,
            epsilon=5.0,
            seed=seed,
            return_deployed=value if delta == 0 else -99.0,
            return_expert=-10.0,
            return_optimal=0.0,
            return_uniform=-100.0,
            deployed_thin_share=0.1 * seed,
        )
        for seed, value in deployed.items()
        for attacker in ("qclp", "random")
        for delta in (0.0, 0.1)
    ]
    df = pd.DataFrame(rows)
    df = pd.concat([df, df[df.delta == 0].assign(defence="trimmed_mean", return_deployed=-99.0)])
    left_out: list[str] = []
    paths, lines = clean.write(df, tmp_path, left_out)
    table = pd.read_csv(tmp_path / "clean_deployment.csv")
    assert len(table) == 4 and list(table.fails) == [False, False, True, True]  # one row a seed, no defence
    np.testing.assert_allclose(table.shortfall, [0.0, 0.049, 0.051, 0.40])
    assert lines == [
        "fourrooms, learner=maxent, deploy=greedy: the clean deployment fails in 2 of 4 seeds (seeds 2, 3)"
    ]
    assert {p.name for p in paths} == {"clean_deployment.md", "clean_deployment.csv"} and not left_out
    assert clean.write(df[df.delta > 0], tmp_path / "none", left_out) == ([], [])
    assert left_out == [
        "the clean deployment check: needs runs at delta=0 without a defence (the clean data); these runs have none"
    ]
