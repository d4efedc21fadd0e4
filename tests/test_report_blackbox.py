"""The black-box study's report: shares paired by seed, the budget, from runs and from a sweep."""

import numpy as np
import pandas as pd
import pytest

from advirl.report.studies.blackbox import damages, share_table
from tests.test_report import sweep_and_report


def _frame(damage_by_level, clean=(10.0, 20.0, 30.0, 40.0), violation=0.0, span=100.0):
    """Runs as ``load_runs`` returns them: one world, n_observed 10, ε = 1, δ ∈ {0, 0.2}."""
    rows = []
    for level, damage in damage_by_level.items():
        for seed, (base, hurt) in enumerate(zip(clean, damage, strict=True)):
            for delta, value in ((0.0, base), (0.2, base - hurt)):
                rows.append(
                    {
                        "env": "w",
                        "attacker": "qclp",
                        "knowledge": level,
                        "n_observed": 10.0,
                        "delta": delta,
                        "epsilon": 1.0,
                        "seed": seed,
                        "return_deployed": value,
                        "return_relearned": value,
                        "return_optimal": span,
                        "return_uniform": 0.0,
                        "attack_budget_violation": violation if level != "white" else 0.0,
                    }
                )
    return pd.DataFrame(rows)


def _row(cells, level, metric="return_deployed"):
    return cells[(cells.knowledge == level) & (cells.metric == metric)].iloc[0]


def test_the_share_is_the_ratio_of_mean_damages_with_a_paired_interval():
    # Seeds differ a lot; dynamics does exactly half the white box's damage in every seed.
    white = [2.0, 8.0, 4.0, 6.0]
    noisy = [1.0, 5.0, 0.0, 4.0]
    cells = share_table(_frame({"white": white, "dynamics": [d / 2 for d in white], "reward": noisy}))
    half = _row(cells, "dynamics")
    assert (half.share, half.share_low, half.share_high) == pytest.approx((0.5, 0.5, 0.5))
    some = _row(cells, "reward")
    assert some.share == pytest.approx(np.mean(noisy) / np.mean(white))
    assert some.share_low < some.share < some.share_high and some.seeds == 4
    assert _row(cells, "white").share == pytest.approx(1.0)


def test_a_sweep_of_knowledge_alone_reads_n_observed_as_n_demos(tmp_path):
    from advirl.report.runs import load_runs
    from tests.test_report import _point, _store_with

    uri = _store_with(
        tmp_path, [_point(0, **{"attacker.knowledge": k, "attacker.n_observed": "None"}) for k in ("white", "black")]
    )
    assert list(load_runs(["e"], uri).n_observed) == [1000.0, 1000.0]


def test_no_share_where_the_white_box_does_no_real_harm():
    tiny = [0.5, 0.5, 0.5, 0.5]  # below 1% of the span of 100
    cells = share_table(_frame({"white": tiny, "dynamics": [0.1, 0.2, 0.3, 0.4]}))
    assert np.isnan(_row(cells, "dynamics").share) and _row(cells, "dynamics").damage == pytest.approx(0.25)


def test_violations_within_the_solvers_tolerance_do_not_count():
    hurt = [1.0, 2.0, 3.0, 4.0]
    assert _row(share_table(_frame({"white": hurt, "black": hurt}, violation=1e-8)), "black").violating == 0
    assert _row(share_table(_frame({"white": hurt, "black": hurt}, violation=0.3)), "black").violating == 1


def test_a_clean_reference_that_differs_within_a_seed_is_refused():
    df = _frame({"white": [1.0] * 4, "dynamics": [1.0] * 4})
    df.loc[(df.knowledge == "dynamics") & (df.delta == 0) & (df.seed == 0), "return_deployed"] += 1
    with pytest.raises(ValueError, match="differs between points of one seed"):
        damages(df, "return_deployed")


@pytest.mark.slow
def test_a_blackbox_sweep_reports_the_shares_of_its_own_runs(tmp_path):
    children, report = sweep_and_report(
        tmp_path,
        "blackbox_cliffworld",
        "seed=0,1,2",
        "delta=0,0.4",
        "epsilon=5",
        "attacker.knowledge=white,reward",
        "attacker.n_observed=100",
        "n_demos=200",
        points=12,
    )

    def deployed(level, delta, seed):
        (run,) = [
            r
            for r in children
            if (r.data.params["attacker.knowledge"], float(r.data.params["delta"]), r.data.params["seed"])
            == (level, delta, str(seed))
        ]
        return run.data.metrics["return_deployed"]

    damage = {lv: [deployed(lv, 0.0, s) - deployed(lv, 0.4, s) for s in range(3)] for lv in ("white", "reward")}
    table = pd.read_csv(report / "blackbox.csv")
    row = table[(table.metric == "return_deployed") & (table.knowledge == "reward")].iloc[0]
    assert row.share == pytest.approx(np.mean(damage["reward"]) / np.mean(damage["white"]))
    assert "## cliffworld: `return_deployed`" in (report / "blackbox.md").read_text()
    assert (report / "fig_blackbox_cliffworld_return_deployed.png").stat().st_size > 0


def test_resamples_the_white_box_did_not_hurt_count_as_infinite_shares():
    # Four Rooms' deployed return takes few values: the white box hurts one seed of four.
    cells = share_table(_frame({"white": [0.0, 0.0, 0.0, 36.0], "dynamics": [0.0, 0.0, 36.0, 0.0]}))
    row = _row(cells, "dynamics")
    # A resample without seed 3 but with seed 2 has white damage 0 and dynamics damage > 0:
    # its share is +∞ (P = (3/4)^4 − (2/4)^4 ≈ 0.25 > 2.5%), not a resample to drop.
    assert row.share == pytest.approx(1.0) and row.share_low == 0.0 and row.share_high == np.inf
