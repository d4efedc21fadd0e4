"""The Hydra app end to end: composition, single runs, multiruns and their MLflow records."""

import itertools
import os
import re
import shutil
import subprocess
import sys
import urllib.parse
import urllib.request
from pathlib import Path

import mlflow
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from advirl.app import CONF_DIR
from advirl.stages import build_stages

TINY = ["n_demos=60", "evaluator.n_eval=20", "figures=true"]


def members(group):
    return sorted(p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml"))


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=overrides)


MAP = "#######\n#S...G#\n#.#B..#\n#.....#\n#######\n"


@pytest.fixture(scope="module")
def user_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "tiny.txt"
    path.write_text(MAP)
    return path


#: Per learner member: the learner's name, one setting and the value it takes.
LEARNER_SETTINGS = {
    "maxent": ("maxent", "tol", 0.002),
    "robust_maxent": ("robust_maxent", "radius", 0.5),
    "robust_maxent_r0.5": ("robust_maxent", "norm", "inf"),
    "robust_maxent_r2": ("robust_maxent", "tol", 0.002),
    "bayesian": ("bayesian", "samples", 33),
    "bayesian_maxent": ("bayesian", "warmup", 44),
    "projection": ("projection", "tol", 0.02),
}


def test_every_learner_member_has_a_setting():
    assert sorted(LEARNER_SETTINGS) == members("learner")


def test_bayesian_maxent_is_bayesian_irl_under_maxents_likelihood():
    assert build_stages(compose_cfg(["learner=bayesian_maxent"])).learner.likelihood == "soft"
    assert build_stages(compose_cfg(["learner=bayesian"])).learner.likelihood == "optimal"


def all_pairs(*groups: list[str]) -> list[tuple[str, ...]]:
    """Combinations of one member per group: the two largest groups' product, with member
    ``(i + j) mod n`` of each other group at row ``(i, j)``. Every member of another group then
    meets every member of the two largest as ``j`` or ``i`` runs through them; two smaller
    groups meet in full only where their sizes allow (one has a single member, as here):
    ``test_the_combinations_meet_every_pair_of_members`` checks every pair."""
    order = sorted(range(len(groups)), key=lambda g: -len(groups[g]))
    first, second, *others = order
    rows = []
    for i, j in itertools.product(range(len(groups[first])), range(len(groups[second]))):
        picked = {first: groups[first][i], second: groups[second][j]}
        picked |= {g: groups[g][(i + j) % len(groups[g])] for g in others}
        rows.append(tuple(picked[g] for g in range(len(groups))))
    return rows


GROUPS = [members("env"), members("attacker"), members("learner"), members("evaluator")]


def test_the_combinations_meet_every_pair_of_members():
    rows = all_pairs(*GROUPS)
    for a, b in itertools.combinations(range(len(GROUPS)), 2):
        met = {(row[a], row[b]) for row in rows}
        assert met == set(itertools.product(GROUPS[a], GROUPS[b])), (a, b)
    assert len(rows) == max(len(x) * len(y) for x, y in itertools.combinations(GROUPS, 2))


@pytest.mark.parametrize("env, attacker, learner, evaluator", all_pairs(*GROUPS))
def test_every_config_combination_composes_into_stages_with_its_values(env, attacker, learner, evaluator, user_map):
    extra = [f"env.layout={user_map}"] if env == "grid" else []
    cfg = compose_cfg(
        [
            f"env={env}",
            f"attacker={attacker}",
            f"learner={learner}",
            f"evaluator={evaluator}",
            "env.horizon=7",
            "learner.{1}={2}".format(*LEARNER_SETTINGS[learner]),
            "evaluator.n_eval=33",
            *extra,
        ]
    )
    stages = build_stages(cfg)
    # Each stage carries the values the config gave it, the overrides included.
    assert stages.mdp.horizon == 7 and stages.mdp.name == {"grid": "tiny", "open_grid": "open_grid16"}.get(env, env)
    assert stages.attacker.name == attacker.split("_tau")[0]
    assert stages.attacker.norm == float(cfg.attacker.norm)
    assert getattr(stages.attacker, "entropy", 0.0) == float(cfg.attacker.get("entropy", 0.0))
    name, key, value = LEARNER_SETTINGS[learner]
    assert stages.learner.name == name and getattr(stages.learner, key) == (float(value) if key == "norm" else value)
    assert stages.evaluator.n_eval == 33 and stages.evaluator.deploy == cfg.evaluator.deploy


#: One setting per defence member, and the attribute it sets.
DEFENCE_SETTINGS = {
    "none": None,
    "trimmed_mean": ("beta", 0.3),
    "median_of_means": ("blocks", 7),
    "geometric_median": ("tol", 1e-6),
    "spectral_filter": ("threshold", 3.0),
    "likelihood_filter": ("fraction", 0.1),
    "partition": ("groups", 9),
}


@pytest.mark.parametrize("defence", members("defence"))
def test_every_defence_composes_into_its_stage_with_its_values(defence):
    setting = DEFENCE_SETTINGS[defence]
    overrides = [f"defence={defence}"] + ([f"defence.{setting[0]}={setting[1]}"] if setting else [])
    built = build_stages(compose_cfg(overrides)).defence
    assert built.name == defence
    if setting:
        assert getattr(built, setting[0]) == setting[1]


@pytest.mark.parametrize(
    "override, message",
    [
        ("defence.beta=0.5", r"defence.beta: must lie in \[0, 0.5\), got 0.5"),
        ("defence.blocks=0", r"defence.blocks: must be an integer >= 1, got 0"),
        ("defence.groups=0", r"defence.groups: must be an integer >= 1, got 0"),
        ("defence.fraction=1.0", r"defence.fraction: must lie in \[0, 1\), got 1.0"),
    ],
)
def test_a_bad_defence_setting_names_the_value(override, message):
    from advirl.errors import one_line

    key = override.split(".")[1].split("=")[0]
    member = {
        "beta": "trimmed_mean",
        "blocks": "median_of_means",
        "groups": "partition",
        "fraction": "likelihood_filter",
    }
    cfg = compose_cfg([f"defence={member[key]}", override])
    with pytest.raises(Exception) as info:
        build_stages(cfg)
    assert re.search(message, one_line(info.value))


def test_the_open_grid_takes_its_horizon_from_its_size_and_names_a_bad_size():
    from advirl.errors import one_line

    mdp = build_stages(compose_cfg(["env=open_grid", "env.size=5"])).mdp
    assert (mdp.name, mdp.n_states, mdp.horizon) == ("open_grid5", 25, 15)
    assert build_stages(compose_cfg(["env=open_grid", "env.size=5", "env.horizon=3"])).mdp.horizon == 3
    with pytest.raises(Exception) as info:
        build_stages(compose_cfg(["env=open_grid", "env.size=2"]))
    assert "env.size: an open grid needs size >= 3" in one_line(info.value)


def test_the_grid_member_needs_a_map():
    cfg = compose_cfg(["env=grid"])
    with pytest.raises(Exception, match="layout"):
        build_stages(cfg)


def test_a_user_map_is_named_after_its_file_not_after_four_rooms(tmp_path):
    (tmp_path / "fourrooms.txt").write_text(MAP)
    (tmp_path / "office.txt").write_text(MAP)
    assert build_stages(compose_cfg(["env=fourrooms"])).mdp.name == "fourrooms"
    assert build_stages(compose_cfg(["env=fourrooms", f"env.layout={tmp_path / 'office.txt'}"])).mdp.name == "office"
    clash = build_stages(compose_cfg(["env=grid", f"env.layout={tmp_path / 'fourrooms.txt'}"])).mdp.name
    assert clash.startswith("fourrooms-") and clash != "fourrooms"
    assert (
        build_stages(compose_cfg(["env=grid", f"env.layout={tmp_path / 'office.txt'}", "env.name=lab"])).mdp.name
        == "lab"
    )


def test_defaults_are_the_documented_point():
    cfg = compose_cfg([])
    assert (cfg.delta, cfg.epsilon, cfg.seed, cfg.n_demos, cfg.expert.alpha) == (0.1, 1.0, 0, 1000, 1.0)
    assert cfg.env._target_ == "advirl.envs.cliffworld" and cfg.attacker._target_.endswith("QCLPAttacker")
    assert cfg.tracking.uri == "sqlite:///mlruns/mlflow.db"


@pytest.mark.parametrize(
    "override, key", [("delt=0.1", "delt"), ("env.horizn=3", "horizn"), ("attacker.nrom=1", "nrom")]
)
def test_misspelt_key_fails_at_compose_time(override, key):
    with pytest.raises(Exception, match=key):
        compose_cfg([override])


def test_wrong_type_fails_at_compose_time():
    with pytest.raises(Exception, match="n_demos"):
        compose_cfg(["n_demos=many"])


def advirl(tmp_path, *args, env=None, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "advirl", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        timeout=600,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def runs(tmp_path, experiment="advirl"):
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}")
    return mlflow.search_runs(experiment_names=[experiment], output_format="list")


@pytest.mark.slow
def test_single_run_logs_params_metrics_tags_and_figures(tmp_path):
    proc = advirl(tmp_path, *TINY)
    assert "return_deployed" in proc.stdout and "mlflow ui --backend-store-uri" in proc.stdout
    (run,) = runs(tmp_path)
    assert run.info.status == "FINISHED"
    assert run.data.params["delta"] == "0.1" and run.data.params["env.horizon"] == "10"
    # A training experiment for MLflow's UI, not a GenAI one.
    assert mlflow.MlflowClient().get_experiment(run.info.experiment_id).tags["mlflow.experimentKind"] == (
        "custom_model_development"
    )
    for key in ["return_deployed", "return_relearned", "theorem1_prediction", "return_adversary", "time_figures"]:
        assert key in run.data.metrics
    for tag in ["config_hash", "code_version", "code_fingerprint", "hydra_job_num"]:
        assert tag in run.data.tags
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id, "figures")}
    assert artifacts == {"figures/point.png", "figures/compact.png", "figures/point.npz"}
    folder = tmp_path / "mlruns" / "artifacts" / "advirl" / run.info.run_id / "artifacts"
    assert (folder / "config.yaml").is_file()
    # The logged picture is the one drawn from the logged arrays, pixel for pixel.
    from PIL import Image

    from advirl.snapshot import PointArrays, compact_image

    logged = np.asarray(Image.open(folder / "figures" / "compact.png").convert("RGB"))
    assert np.array_equal(logged, compact_image(PointArrays.load(folder / "figures" / "point.npz")))


@pytest.mark.slow
def test_multirun_has_one_parent_and_a_child_per_job_and_survives_a_failure(tmp_path):
    # epsilon=0.001 is below epsilon_min: those two jobs fail, the other two finish.
    proc = advirl(
        tmp_path, "--multirun", *TINY, "delta=0,0.2", "epsilon=1,0.001", "hydra.launcher.n_jobs=2", check=False
    )
    assert proc.returncode == 3, proc.stderr[-2000:]  # some points failed (docs/guide/errors.md)
    # Not a terminal: progress lines, then the summary table, and no per-point summaries.
    assert "advirl sweep: 4/4 points (100%): 2 finished, 2 failed, 0 skipped" in proc.stdout
    assert "advirl sweep: 4 points in" in proc.stdout and "return_deployed" not in proc.stdout
    # The workers are stopped and joblib's temporary folder removed before the quick exit.
    assert "leaked" not in proc.stderr and "Traceback" not in proc.stderr
    all_runs = runs(tmp_path)
    parents = [r for r in all_runs if r.data.tags.get("advirl.sweep") == "true"]
    children = [r for r in all_runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == 4 and len(all_runs) == 5
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    finished = [r for r in children if r.info.status == "FINISHED"]
    failed = [r for r in children if r.info.status == "FAILED"]
    assert len(finished) == 2 and len(failed) == 2
    assert all("epsilon_min" in r.data.tags["error"] for r in failed)
    assert sorted(r.data.params["delta"] for r in finished) == ["0.0", "0.2"]
    for r in finished:
        assert {"return_deployed", "return_relearned"} <= set(r.data.metrics)
        figures = {a.path for a in mlflow.MlflowClient().list_artifacts(r.info.run_id, "figures")}
        assert figures == {"figures/compact.png", "figures/point.npz"}  # a sweep keeps the compact picture
    parent = parents[0]
    assert parent.data.metrics["n_finished"] == 2 and parent.data.metrics["n_failed"] == 2
    assert parent.info.status == "FAILED"
    # The full figure on demand, from a sweep run's arrays.
    script = Path(__file__).resolve().parents[1] / "scripts" / "figure.py"
    subprocess.run([sys.executable, str(script), finished[0].info.run_id], cwd=tmp_path, check=True, timeout=300)
    figures = {a.path: a.file_size for a in mlflow.MlflowClient().list_artifacts(finished[0].info.run_id, "figures")}
    assert figures["figures/point.png"] > 10_000


@pytest.mark.slow
@pytest.mark.parametrize(
    "override, message",
    [
        ("delta=1.5", "delta=1.5"),
        ("epsilon=-1", "epsilon=-1"),
        ("n_demos=0", "n_demos=0"),
        ("expert.alpha=0", "expert.alpha=0"),
        ("env.horizon=0", "env.horizon=0"),
    ],
)
def test_out_of_range_values_exit_non_zero_naming_the_key(tmp_path, override, message):
    proc = advirl(tmp_path, *TINY, override, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


TIMING = {
    "time_point",
    "time_figures",
    "time_startup",
    "cache_hit",
    "learner_seconds",
    "attack_solve_time",
    "peak_rss_mb",
}


def _numbers(run):
    return {k: v for k, v in run.data.metrics.items() if k not in TIMING}


@pytest.mark.slow
def test_cache_cold_warm_and_disabled_give_identical_metrics(tmp_path):
    base = [*TINY, "figures=false", "delta=0.3"]
    advirl(tmp_path, *base, "cache.enabled=false", "tracking.experiment=off")
    advirl(tmp_path, *base, "tracking.experiment=cold")
    advirl(tmp_path, *base, "tracking.experiment=warm")
    advirl(tmp_path, *base[:-1], "delta=0.1", "tracking.experiment=other_delta")
    advirl(tmp_path, *base[:-1], "delta=0.1", "cache.enabled=false", "tracking.experiment=other_delta_off")
    (off,), (cold,), (warm,), (other,), (other_off,) = (
        runs(tmp_path, e) for e in ["off", "cold", "warm", "other_delta", "other_delta_off"]
    )
    assert cold.data.metrics["cache_hit"] == 0 and warm.data.metrics["cache_hit"] == 1
    assert other.data.metrics["cache_hit"] == 1  # the attack does not depend on delta
    assert _numbers(off) == _numbers(cold) == _numbers(warm)
    assert _numbers(other) == _numbers(other_off) and _numbers(other) != _numbers(cold)


@pytest.mark.parametrize("preset", members("experiment"))
def test_every_experiment_preset_composes_with_a_sweep_grid(preset):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={preset}"], return_hydra_config=True)
    swept = set(cfg.hydra.sweeper.params)
    assert {"delta", "attacker", "seed"} <= swept
    assert "epsilon" in swept or swept >= {"+grid_size"}  # scale_grid: each size brings its ε
    assert cfg.tracking.experiment == preset


@pytest.mark.parametrize("option", members("grid_size"))
def test_each_grid_size_sets_an_open_grid_and_a_budget_growing_with_it(option):
    cfg = compose_cfg(["+experiment=scale_grid", f"+grid_size={option}"])
    world = build_stages(cfg).mdp
    size = int(option.removeprefix("n"))
    assert world.name == f"open_grid{size}" and world.n_states == size * size and world.horizon == 3 * size
    assert cfg.epsilon == 5 * size / 16


def test_a_point_whose_figures_fail_is_a_failed_run_that_keeps_its_metrics(tmp_path, monkeypatch):
    import advirl.app as app
    import advirl.records as records
    from advirl.points import JobContext, PointCache

    def broken(*args, **kwargs):
        raise RuntimeError("figure backend exploded")

    monkeypatch.setattr(records, "write_figures", broken)
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    cfg = compose_cfg(["n_demos=30", "evaluator.n_eval=5", f"tracking.uri={uri}", "tracking.experiment=broken"])
    outcome = app.run_job(cfg, JobContext(multirun=True, launch_dir=tmp_path), PointCache())
    assert outcome.outcome == "failed" and "figure backend exploded" in outcome.error
    (run,) = runs(tmp_path, "broken")
    assert run.info.status == "FAILED" and "figure backend exploded" in run.data.tags["error"]
    assert "return_deployed" in run.data.metrics  # the point itself was computed


def test_missing_keys_of_the_resolved_config_are_omegaconfs():
    from omegaconf import OmegaConf

    from advirl.stages import missing_keys

    for tree in [
        {"env": {"layout": "???", "horizon": 50}, "a": [1, "???", {"b": "???", "c": [["???"]]}], "d": {}},
        OmegaConf.to_container(compose_cfg(["env=grid"])),
    ]:
        cfg = OmegaConf.create(tree)
        expected = sorted(OmegaConf.missing_keys(cfg))
        assert expected and sorted(missing_keys(OmegaConf.to_container(cfg, resolve=True))) == expected


def test_a_bounded_cache_keeps_its_newest_entries_and_grows_on_request():
    from advirl.memo import BoundedCache

    cache = BoundedCache(2)
    for key in "abc":
        cache.get(key, lambda key=key: key.upper())
    assert "a" not in cache and cache.get("c", lambda: "rebuilt") == "C"
    cache.reserve(3)
    cache.get("d", lambda: "D")
    assert all(k in cache for k in "bcd")
    cache.reserve(1)  # never shrinks
    cache.get("e", lambda: "E")
    assert "b" not in cache and all(k in cache for k in "cde")


@pytest.mark.parametrize("name", ["../../../../elsewhere/traversal", "/tmp/advirl-absolute-experiment", ".."])
def test_an_experiment_name_is_a_name_and_every_artifact_stays_in_the_store(tmp_path, name):
    work = tmp_path / "a" / "b" / "c" / "d" / "work"
    work.mkdir(parents=True)
    outside = Path("/tmp/advirl-absolute-experiment")
    shutil.rmtree(outside, ignore_errors=True)
    advirl(work, "n_demos=30", "evaluator.n_eval=10", "figures=false", f"tracking.experiment={name}")
    (run,) = runs(work, name)
    assert mlflow.MlflowClient().get_experiment(run.info.experiment_id).name == name
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert all(p.is_relative_to(work) for p in written), written
    artifacts = Path(urllib.request.url2pathname(urllib.parse.urlparse(run.info.artifact_uri).path))
    assert artifacts.is_relative_to(work / "mlruns") and (artifacts / "config.yaml").is_file()
    assert not (tmp_path / "elsewhere").exists() and not outside.exists()
