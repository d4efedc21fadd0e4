"""scripts/compare_runs.py: points matched by their params, metrics compared bit for bit, timings left out."""

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from compare_runs import compare, compared


def _points(values: dict[str, list[float]], seeds=(0, 1, 2)) -> pd.DataFrame:
    index = pd.MultiIndex.from_tuples([(str(s), "0.1") for s in seeds], names=["params.seed", "params.delta"])
    return pd.DataFrame(values, index=index)


def test_equal_points_are_bit_for_bit_and_a_last_bit_difference_is_not():
    before = _points({"return_deployed": [1.0, 2.0, np.nan], "time_point": [0.1, 0.2, 0.3]})
    same = _points({"return_deployed": [1.0, 2.0, np.nan], "time_point": [9.0, 9.0, 9.0]})
    table, only_before, only_after = compare(before, same)
    assert (only_before, only_after) == (0, 0)
    assert table.metric.tolist() == ["return_deployed"]  # the timing is not compared
    assert table.bit_for_bit.item() and table.points.item() == 2 and table.equal.item() == 2

    nudged = _points({"return_deployed": [1.0, np.nextafter(2.0, 3.0), np.nan]})
    (row,) = compare(before, nudged)[0].itertuples()
    assert not row.bit_for_bit and row.equal == 1 and row.max_abs_diff == np.nextafter(2.0, 3.0) - 2.0


def test_a_metric_that_turns_nan_and_a_missing_point_are_differences():
    before = _points({"return_relearned": [1.0, 2.0, 3.0]})
    after = _points({"return_relearned": [1.0, 2.0, np.nan]})
    assert not compare(before, after)[0].bit_for_bit.item()
    fewer = _points({"return_relearned": [1.0, 2.0]}, seeds=(0, 1))
    table, only_before, only_after = compare(before, fewer)
    assert table.bit_for_bit.item() and (only_before, only_after) == (1, 0)


def test_timings_memory_and_cache_hits_are_never_compared():
    assert not any(map(compared, ["time_point", "time_figures", "peak_rss_mb", "cache_hit", "learner_seconds"]))
    assert all(map(compared, ["return_deployed", "attack_distance", "learner_iterations", "attack_fits"]))
