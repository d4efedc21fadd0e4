"""The learner-aware study's report: pairing by seed within a deployment, its tables, and a small sweep."""

import numpy as np
import pandas as pd
import pytest

from advirl.report.stats import drop_table
from advirl.report.studies.learner_aware import after_sampling, headline_lines, objective_lines
from tests.test_report import _point, _store_with, sweep_and_report

SPAN = 100.0


def _frame(drops, clean=(50.0, 60.0, 70.0)):
    """Runs as ``load_runs`` returns them, one world, ε = 1: ``drops[deploy][(attacker, δ)]``
    is each seed's drop from its clean value under that deployment (clean values differ by
    deployment: 0 for greedy, +5 for soft)."""
    rows = []
    for deploy, by_cell in drops.items():
        shift = 0.0 if deploy == "greedy" else 5.0
        cells = {(a, 0.0): [0.0] * len(clean) for a in ("qclp", "learner_aware", "random")} | by_cell
        for (attacker, delta), per_seed in cells.items():
            for seed, (base, drop) in enumerate(zip(clean, per_seed, strict=True)):
                rows.append(
                    dict(
                        env="w",
                        deploy=deploy,
                        attacker=attacker,
                        delta=delta,
                        epsilon=1.0,
                        seed=seed,
                        return_deployed=base + shift - drop,
                        return_relearned=base + shift - drop,
                        return_optimal=SPAN,
                        return_uniform=0.0,
                        attack_expected_deployed=-drop,
                        attack_expected_deployed_qclp=-0.5 * drop,
                    )
                )
    return pd.DataFrame(rows)


def test_drops_are_paired_by_seed_within_each_deployment():
    df = _frame(
        {
            "greedy": {("learner_aware", 0.1): [3.0] * 3, ("qclp", 0.1): [1.0, 2.0, 3.0]},
            "soft": {("learner_aware", 0.1): [1.0] * 3, ("qclp", 0.1): [1.0] * 3},
        }
    )
    cells = drop_table(df, "deploy", ("learner_aware", "qclp", "random")).set_index(["deploy", "metric", "attacker"])
    greedy = cells.loc[("greedy", "return_deployed", "learner_aware")]
    assert (greedy.mean_drop, greedy.low, greedy.high) == pytest.approx((3.0, 3.0, 3.0))  # its own clean return
    assert cells.loc[("soft", "return_deployed", "learner_aware")].clean == pytest.approx(65.0)
    sampled = after_sampling(df).set_index(["deploy", "metric"]).loc[("greedy", "return_deployed")]
    assert (sampled.cells, sampled.aware_worse, sampled.qclp_worse) == (1, 0, 0)  # 3 − {1, 2, 3}: the interval spans 0
    equal = after_sampling(df).set_index(["deploy", "metric"]).loc[("soft", "return_deployed")]
    assert (equal.aware_worse, equal.qclp_worse) == (0, 0) and equal.points.startswith("0.00")


def test_the_headline_compares_ten_percent_poisoned_with_half_random_data():
    big, small = [30.0, 31.0, 32.0], [1.0, 1.5, 2.0]
    df = _frame({"greedy": {("learner_aware", 0.1): big, ("qclp", 0.1): small, ("random", 0.5): [10.0] * 3}})
    (row,) = [line for line in headline_lines(df) if "| greedy | return_deployed |" in line]
    aware, qclp = row.split(" | ")[4:6]
    assert aware.startswith("holds: 31.00 vs 10.00") and qclp.startswith("does not hold: 1.50 vs 10.00")


def test_the_objective_table_counts_points_where_the_attack_is_at_or_below_the_qclp():
    df = _frame({"greedy": {("learner_aware", 0.1): [2.0, 0.0, 4.0]}})
    df.loc[(df.attacker == "learner_aware") & (df.seed == 1), "attack_expected_deployed"] = 1.0  # above the QCLP's 0
    (row,) = [line for line in objective_lines(df) if "| greedy |" in line]
    assert row.startswith("| w | greedy | 3 | 2 | 2 |")


def test_runs_of_two_deployments_are_refused_by_every_other_report(tmp_path):
    from advirl.report import MixedRunsError, build_report

    points = [_point(0, **{"evaluator.deploy": "greedy"}), _point(1, **{"evaluator.deploy": "soft"})]
    with pytest.raises(MixedRunsError, match=r"evaluator.deploy \(\['greedy', 'soft'\]\)"):
        build_report(["e"], _store_with(tmp_path, points), tmp_path / "out")


@pytest.mark.slow
def test_a_learner_aware_sweep_reports_its_drops_from_its_runs(tmp_path):
    children, report = sweep_and_report(
        tmp_path,
        "learner_aware_cliffworld",
        "seed=0,1",
        "delta=0,0.5",
        "epsilon=5",
        "n_demos=100",
        points=24,
    )

    def deployed(deploy, delta, seed):
        (run,) = [
            r
            for r in children
            if r.data.tags["attacker"] == "learner_aware"
            and (r.data.params["evaluator.deploy"], float(r.data.params["delta"]), r.data.params["seed"])
            == (deploy, delta, str(seed))
        ]
        return run.data.metrics["return_deployed"]

    table = pd.read_csv(report / "learner_aware.csv")
    for deploy in ("greedy", "soft"):
        row = table[
            (table.metric == "return_deployed") & (table.deploy == deploy) & (table.attacker == "learner_aware")
        ].iloc[0]
        expected = [deployed(deploy, 0.0, s) - deployed(deploy, 0.5, s) for s in (0, 1)]
        assert row.mean_drop == pytest.approx(np.mean(expected))
    assert (report / "fig_learner_aware_greedy_return_deployed.png").stat().st_size > 10_000
    assert "## The headline under deployment" in (report / "learner_aware.md").read_text()
