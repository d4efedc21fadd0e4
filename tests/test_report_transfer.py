"""The transfer study's report: drops paired by seed per learner, the headline, and a small sweep."""

import numpy as np
import pandas as pd
import pytest

from advirl.report.stats import drop_table
from advirl.report.studies.transfer import mixed_only, verdicts
from tests.test_report import sweep_and_report

SPAN = 100.0


def _frame(drops, clean=(50.0, 60.0, 70.0)):
    """Runs as ``load_runs`` returns them: one world, ε = 1; ``drops[learner][(attacker, δ)]``
    is the drop of each seed from its clean value."""
    rows = []
    for learner, by_cell in drops.items():
        for attacker in ("qclp", "random"):
            for seed, base in enumerate(clean):
                rows.append(
                    dict(
                        env="w",
                        learner=learner,
                        attacker=attacker,
                        delta=0.0,
                        epsilon=1.0,
                        seed=seed,
                        return_deployed=base,
                        return_relearned=base,
                        return_optimal=SPAN,
                        return_uniform=0.0,
                    )
                )
        for (attacker, delta), per_seed in by_cell.items():
            for seed, (base, drop) in enumerate(zip(clean, per_seed, strict=True)):
                rows.append(
                    dict(
                        env="w",
                        learner=learner,
                        attacker=attacker,
                        delta=delta,
                        epsilon=1.0,
                        seed=seed,
                        return_deployed=base - drop,
                        return_relearned=base - drop,
                        return_optimal=SPAN,
                        return_uniform=0.0,
                    )
                )
    return pd.DataFrame(rows)


def test_drops_are_paired_with_the_same_learners_clean_return():
    # The seeds' clean returns differ by 10 each; the drop is the same 2.0 in every seed.
    df = _frame({"a": {("qclp", 0.1): [2.0, 2.0, 2.0], ("random", 0.1): [1.0, 2.0, 3.0]}})
    cells = drop_table(df)
    row = cells[(cells.metric == "return_deployed") & (cells.attacker == "qclp")].iloc[0]
    assert (row.mean_drop, row.low, row.high, row.seeds) == pytest.approx((2.0, 2.0, 2.0, 3))
    spread = cells[(cells.metric == "return_deployed") & (cells.attacker == "random")].iloc[0]
    assert spread.mean_drop == pytest.approx(2.0) and spread.low < 2.0 < spread.high


def test_the_headline_and_malicious_against_random_per_learner():
    big, small = [30.0, 31.0, 32.0], [1.0, 1.5, 2.0]
    df = _frame(
        {
            # Malicious at 10% hurts more than random at 50%, and more than random at 10%.
            "holds": {("qclp", 0.1): big, ("random", 0.1): small, ("qclp", 0.5): big, ("random", 0.5): small},
            # Random data hurt more at every δ.
            "fails": {("qclp", 0.1): small, ("random", 0.1): big, ("qclp", 0.5): small, ("random", 0.5): big},
            # Random data at 50% barely hurts: the headline holds trivially.
            "trivial": {
                ("qclp", 0.1): [0.5] * 3,
                ("random", 0.1): [0.0] * 3,
                ("qclp", 0.5): [0.5] * 3,
                ("random", 0.5): [0.1, 0.2, 0.3],
            },
        }
    )
    found = verdicts(df).set_index(["learner", "metric"]).xs("return_deployed", level="metric")
    assert found.loc["holds", "eps1_verdict"] == "holds" and found.loc["holds", "malicious_worse"] == 2
    assert found.loc["holds", "eps1_malicious"] == pytest.approx(np.mean(big))
    assert found.loc["fails", "eps1_verdict"] == "does not hold" and found.loc["fails", "random_worse"] == 2
    assert found.loc["trivial", "eps1_verdict"].startswith("holds trivially")


def test_without_the_headlines_cells_it_says_so():
    df = _frame({"a": {("qclp", 0.25): [1.0] * 3, ("random", 0.25): [1.0] * 3}})
    assert verdicts(df).iloc[0]["eps1_verdict"].startswith("not measured")


def test_a_samplers_unmixed_fits_are_left_out_and_counted_with_the_seeds_whose_clean_fit_did_not_mix():
    df = _frame({"maxent": {("qclp", 0.1): [1.0] * 3}, "bayesian": {("qclp", 0.1): [5.0, 6.0, 7.0]}})
    sampled = df.learner == "bayesian"
    df["learner_rhat"] = np.where(sampled, 1.0, np.nan)
    df["learner_converged"] = 1.0
    unmixed = sampled & (df.seed == 2) & (df.delta == 0.1) & (df.attacker == "qclp")
    df.loc[unmixed, ["learner_rhat", "learner_converged"]] = [3.8, 0.0]  # one poisoned fit of seed 2
    left_out: list[str] = []
    kept = mixed_only(df, left_out)
    assert len(kept) == len(df) - 1  # that point alone: seed 2's clean fit mixed
    assert left_out == [
        "w, learner=bayesian: 1 of 9 points left out of the tables, figures and verdicts: their chains did not "
        "mix (split-R̂ > 1.05 or ESS < 200 in some weight)"
    ]
    cells = drop_table(kept)
    row = cells[(cells.learner == "bayesian") & (cells.metric == "return_deployed")].iloc[0]
    assert (row.mean_drop, row.seeds) == pytest.approx((5.5, 2))  # seeds 0 and 1, each against its clean point
    # A clean fit that did not mix takes its seed's points of that learner with it.
    clean = sampled & (df.seed == 1) & (df.delta == 0)
    df.loc[clean, ["learner_rhat", "learner_converged"]] = [2.0, 0.0]
    left_out = []
    kept = mixed_only(df, left_out)
    assert not ((kept.learner == "bayesian") & (kept.seed == 1)).any() and (kept.learner == "maxent").sum() == 9
    assert len(kept) == len(df) - 1 - ((df.learner == "bayesian") & (df.seed == 1)).sum()
    assert left_out[0].endswith("; every point of the 1 seed(s) whose clean fit did not mix")
    cells = drop_table(kept)
    row = cells[(cells.learner == "bayesian") & (cells.metric == "return_deployed")].iloc[0]
    assert (row.mean_drop, row.seeds) == pytest.approx((5.0, 1))  # seed 0 alone
    plain = df[~sampled].drop(columns="learner_rhat")
    assert mixed_only(plain, left_out).equals(plain) and len(left_out) == 1  # no sampler: nothing left out


@pytest.mark.slow
def test_a_transfer_sweep_reports_each_learners_drops_from_its_runs(tmp_path):
    children, report = sweep_and_report(
        tmp_path,
        "transfer_cliffworld",
        "seed=0,1",
        "delta=0,0.4",
        "epsilon=5",
        "attacker=qclp",
        "learner=maxent,projection",
        "n_demos=100",
        points=8,
    )

    def deployed(learner, delta, seed):
        (run,) = [
            r
            for r in children
            if (r.data.tags["learner"], float(r.data.params["delta"]), r.data.params["seed"])
            == (learner, delta, str(seed))
        ]
        return run.data.metrics["return_deployed"]

    table = pd.read_csv(report / "transfer.csv")
    for learner in ("maxent", "projection"):
        row = table[(table.metric == "return_deployed") & (table.learner == learner)].iloc[0]
        assert row.mean_drop == pytest.approx(
            np.mean([deployed(learner, 0.0, s) - deployed(learner, 0.4, s) for s in (0, 1)])
        )
    assert "## cliffworld: `return_deployed`" in (report / "transfer.md").read_text()
    assert (report / "fig_transfer_cliffworld_return_deployed.png").stat().st_size > 0
