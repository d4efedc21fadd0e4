"""The sensitivity study's table (advirl.report.settings): verdicts side by side, and which survive."""

import itertools

import numpy as np
import pandas as pd
import pytest

from advirl.report.settings import headline_rows, markdown, short_verdict, survival, verdict_table, verdict_word
from advirl.report.stats import HEADLINE, Claim, headline


@pytest.mark.parametrize(
    "verdict, word",
    [
        ("holds", "holds"),
        ("holds (trivially: 50% random data lowers it by under 1% of the span)", "holds"),
        ("does not hold", "does not hold"),
        ("partly", "partly"),
        ("not measured (needs δ=0.1 and δ=0.5)", "not measured"),
        ("exceeded", "exceeded"),
    ],
)
def test_a_verdict_compares_by_its_word_not_its_qualifier(verdict, word):
    assert verdict_word(verdict) == word


def test_a_trivial_verdict_says_so_in_short():
    assert short_verdict("holds (trivially: 50% random data lowers it by under 1% of the span)") == "holds trivially"
    assert short_verdict("holds trivially (50% random data lowers it by under 1% of the span)") == "holds trivially"
    assert short_verdict("partly") == "partly"


def test_a_verdict_survives_only_where_every_measured_setting_agrees():
    assert survival(["holds", "holds (trivially: …)", "holds"]) == "holds"
    assert survival(["holds", "does not hold"]) == "depends"
    assert survival(["partly", "not measured", "partly"]) == "partly"
    assert survival(["not measured", "not measured"]) == "not measured"


def test_the_table_has_a_row_per_claim_and_a_column_per_setting():
    def claim(number, world, verdict):
        return Claim(number, f"claim {number}", world, "return_deployed", "numbers", verdict)

    table = verdict_table(
        {
            "a": [claim(1, "w", "holds"), claim(3, "w", "partly")],
            "b": [claim(1, "w", "does not hold"), claim(3, "w", "partly"), claim(3, "v", "holds")],
        }
    )
    assert list(table.columns) == ["a", "b", "survives", "measured"]
    assert table.loc[(1, "claim 1", "w", "return_deployed")].tolist() == ["holds", "does not hold", "depends", 2]
    assert table.loc[(3, "claim 3", "w", "return_deployed")].tolist() == ["partly", "partly", "partly", 2]
    # Measured at one setting only: it survives the settings that measured it, and says how many.
    row = table.loc[(3, "claim 3", "v", "return_deployed")]
    assert pd.isna(row["a"]) and row["survives"] == "holds" and row["measured"] == 1
    assert any(line.endswith("| — | holds | **holds** (measured at 1 of 2) |") for line in markdown(table, ["a", "b"]))


def test_the_headline_rows_are_the_drops_paired_by_seed():
    # Clean 10 and 12; 10% QCLP data give 7 and 9 (drops 3, 3); 50% random 9 and 12 (1, 0).
    returns = {(0, "qclp"): (10, 12), (0, "random"): (10, 12), (0.1, "qclp"): (7, 9), (0.5, "random"): (9, 12)}
    rows = [
        dict(
            env="w",
            deploy="greedy",
            attacker=attacker,
            delta=delta,
            epsilon=5.0,
            seed=seed,
            return_deployed=values[seed],
            return_relearned=values[seed],
            return_optimal=20.0,
            return_uniform=0.0,
        )
        for ((delta, attacker), values), seed in itertools.product(returns.items(), (0, 1))
    ]
    (deployed, relearned) = headline_rows(pd.DataFrame(rows), "deploy", HEADLINE)
    assert deployed["metric"] == "return_deployed" and relearned["metric"] == "return_relearned"
    assert deployed["malicious"] == pytest.approx(3.0) and deployed["random"] == pytest.approx(0.5)
    assert deployed["verdict"] == "holds" and deployed["difference"].startswith("2.50 [")
    # Without the random data: one row saying so, not a silent gap.
    (alone, _) = headline_rows(pd.DataFrame(rows).query("attacker == 'qclp'"), "deploy", HEADLINE)
    assert alone["verdict"] == "not measured"


def test_a_headline_whose_cell_lost_every_point_is_not_measured():
    # The transfer report leaves unmixed fits out: here every 50%-random point of the cell.
    index = pd.MultiIndex.from_product([[0.1, 0.5], [5.0], [0, 1]], names=["delta", "epsilon", "seed"])
    seeds = pd.DataFrame({"qclp": [7.0, 9.0, 8.0, 8.0], "random": [9.0, 9.0, np.nan, np.nan]}, index=index)
    seeds["clean"] = [10.0, 12.0, 10.0, 12.0]
    assert headline(seeds, 5.0, 20.0, "")["verdict"].startswith("not measured")
