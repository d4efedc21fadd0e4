"""Reliability: the error catalogue, sweeps that lose nothing, resume, and determinism."""

import time
from pathlib import Path

import pytest

from tests.test_app import TIMING, _numbers, advirl, runs

REPO = Path(__file__).resolve().parents[1]
FAST = ["n_demos=30", "evaluator.n_eval=10", "figures=false"]


def _layout(tmp_path, text):
    path = tmp_path / "map.txt"
    path.write_text(text)
    return f"env.layout={path}"


CATALOGUE = [
    ("unknown env", ["env=moon"], "Could not find 'env/moon'"),
    ("unknown attacker", ["attacker=magic"], "Could not find 'attacker/magic'"),
    ("unknown learner", ["learner=bc"], "Could not find 'learner/bc'"),
    ("delta above 1", ["delta=1.5"], "delta=1.5: the contamination ratio must lie in [0, 1]"),
    ("delta below 0", ["delta=-0.1"], "delta=-0.1"),
    ("negative epsilon", ["epsilon=-1"], "epsilon=-1.0: the stealth budget must be >= 0"),
    ("epsilon below epsilon_min", ["epsilon=0.001"], "use epsilon >="),
    ("no demonstrations", ["n_demos=0"], "n_demos=0: needs at least 1 demonstration"),
    ("horizon below 1", ["env.horizon=0"], "env.horizon=0: the horizon must be >= 1"),
    ("non-positive alpha", ["expert.alpha=0"], "expert.alpha=0.0: the soft expert's temperature must be > 0"),
    ("ragged map", ["env=fourrooms", "MAP:#####\n#S.G#\n####\n"], "layout: row 2 has 4 characters"),
    ("map without S", ["env=fourrooms", "MAP:#####\n#..G#\n#####\n"], "exactly one start cell 'S'"),
    ("map without G", ["env=fourrooms", "MAP:#####\n#S..#\n#####\n"], "at least one goal cell 'G'"),
    ("unreachable G", ["env=fourrooms", "MAP:#####\n#S#G#\n#####\n"], "no goal cell 'G' can be reached"),
    ("unknown map characters", ["env=fourrooms", "MAP:#####\n#S?G#\n#####\n"], "unknown characters ['?']"),
    ("transition rows not summing to 1", ["hydra.searchpath=[file://TESTCONF]", "env=leaky", "trusted_targets=true"],
     "transitions: row (s=1, a=0) sums to 0.9"),
    ("untrusted target", ["hydra.searchpath=[file://TESTCONF]", "env=leaky"],
     "env._target_='tests.bad_worlds.leaky' is outside the advirl package"),
    ("solver failure", ["+attacker.solver_options.max_iter=1"], "solver CLARABEL returned status"),
    ("learner NaN", ["learner.optimizer=gradient", "learner.step=plain", "learner.lr=1e300",
                     "learner.weight_bound=inf"], "learner weights exploded"),
    ("unreachable tracking server", ["tracking.uri=http://127.0.0.1:9"], "tracking.uri=http://127.0.0.1:9 is unreachable"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, overrides, message", CATALOGUE, ids=[row[0] for row in CATALOGUE])
def test_error_catalogue(tmp_path, name, overrides, message):
    args = []
    for item in overrides:
        if item.startswith("MAP:"):
            item = _layout(tmp_path, item[4:])
        args.append(item.replace("TESTCONF", str(REPO / "tests" / "conf")))
    proc = advirl(tmp_path, *FAST, *args, env={"PYTHONPATH": str(REPO)}, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    if name == "unreachable tracking server":
        assert not (tmp_path / ".cache").exists()  # refused before any compute


def test_full_error_shows_the_traceback(tmp_path):
    proc = advirl(tmp_path, *FAST, "delta=2", env={"HYDRA_FULL_ERROR": "1"}, check=False)
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "delta=2.0" in proc.stderr


@pytest.mark.slow
def test_forty_job_sweep_loses_nothing(tmp_path):
    start = time.perf_counter()
    proc = advirl(tmp_path, "--multirun", *FAST, "seed=range(40)", "hydra.launcher.n_jobs=2")
    seconds = time.perf_counter() - start
    assert "locked" not in proc.stderr
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 40
    assert sorted(int(r.data.params["seed"]) for r in children) == list(range(40))
    assert all(r.info.status == "FINISHED" for r in children)
    (parent,) = [r for r in runs(tmp_path) if r.data.tags.get("advirl.sweep") == "true"]
    assert parent.data.metrics["n_finished"] == 40 and parent.data.metrics["n_jobs"] == 40
    assert parent.info.status == "FINISHED"
    print(f"40-job sweep: {seconds:.1f} s")


@pytest.mark.slow
def test_resume_runs_only_the_missing_points(tmp_path):
    # A first, partial sweep with one failing point (epsilon below epsilon_min at seed 2).
    advirl(tmp_path, "--multirun", *FAST, "seed=range(4)", "epsilon=1")
    advirl(tmp_path, "--multirun", *FAST, "seed=range(6)", "epsilon=1")
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 6
    assert len({r.data.tags["config_hash"] for r in children}) == 6
    second = max((r for r in runs(tmp_path) if r.data.tags.get("advirl.sweep") == "true"),
                 key=lambda r: r.info.start_time)
    assert second.data.metrics["n_skipped"] == 4 and second.data.metrics["n_finished"] == 2
    # skip_finished=false runs everything again.
    advirl(tmp_path, "--multirun", *FAST, "seed=range(2)", "epsilon=1", "tracking.skip_finished=false")
    assert len([r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]) == 8


@pytest.mark.slow
def test_failed_points_are_retried_on_resume(tmp_path):
    advirl(tmp_path, "--multirun", *FAST, "seed=0,1", "epsilon=1,0.001")
    advirl(tmp_path, "--multirun", *FAST, "seed=0,1", "epsilon=1,0.001")
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert sum(r.info.status == "FINISHED" for r in children) == 2  # not re-run
    assert sum(r.info.status == "FAILED" for r in children) == 4  # failed twice


@pytest.mark.slow
def test_metrics_do_not_depend_on_the_number_of_workers(tmp_path):
    grid = ["seed=0,1", "delta=0,0.3", "epsilon=1,2.5"]
    advirl(tmp_path, "--multirun", *FAST, *grid, "hydra.launcher.n_jobs=1", "tracking.experiment=one",
           "cache.enabled=false")
    advirl(tmp_path, "--multirun", *FAST, *grid, "hydra.launcher.n_jobs=2", "tracking.experiment=two")

    def by_point(experiment):
        children = [r for r in runs(tmp_path, experiment) if "mlflow.parentRunId" in r.data.tags]
        return {(r.data.params["seed"], r.data.params["delta"], r.data.params["epsilon"]): _numbers(r)
                for r in children}

    one, two = by_point("one"), by_point("two")
    assert len(one) == 8 and one == two
    assert not TIMING & set(next(iter(one.values())))
