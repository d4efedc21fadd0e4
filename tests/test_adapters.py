"""Each private API advirl uses, and its public fallback: both paths run, with the same answers."""

import importlib
import os
import signal
import sys
import time

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from mlflow.tracking import MlflowClient

from advirl import tracking
from advirl.adapters import hydra as hydra_adapter
from advirl.adapters import lbfgsb
from advirl.adapters import loky as loky_adapter
from advirl.adapters import mlflow as mlflow_adapter
from advirl.app import CONF_DIR
from advirl.envs import cliffworld
from advirl.learners import MaxEntIRL
from advirl.workers import executor as worker_executor

# --- scipy's setulb ---


def _quadratic(n, seed=0):
    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(n, n))
    H, b = Q @ Q.T / n + np.eye(n) * 0.1, rng.normal(size=n) * 4

    def f(w):
        return float(0.5 * w @ H @ w - b @ w + np.exp(0.2 * w).sum()), H @ w - b + 0.2 * np.exp(0.2 * w)

    return f


@pytest.mark.parametrize("n, bound, max_iter", [(20, 1.0, 40), (60, 5.0, 8)])
def test_the_public_driver_makes_the_direct_steps_iterates_bit_for_bit(n, bound, max_iter):
    f = _quadratic(n)
    runs = []
    for steps in (lbfgsb.direct_steps, lbfgsb.minimize_steps):
        seen, run = [], steps(np.zeros(n), np.full(n, -bound), np.full(n, bound), 10, max_iter, 100)
        request = next(run)
        with pytest.raises(StopIteration) as done:
            while True:
                kind, x = request
                seen.append((kind, x))
                request = run.send(f(x) if kind == "evaluate" else None)
        runs.append((seen, done.value.value))
    (direct, end_direct), (public, end_public) = runs
    assert [k for k, _ in direct] == [k for k, _ in public]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(direct, public, strict=True))
    assert np.array_equal(end_direct[0], end_public[0]) and end_direct[1:] == end_public[1:]


def test_a_public_run_closed_early_lets_its_thread_end():
    import threading
    import time

    before = threading.active_count()
    run = lbfgsb.minimize_steps(np.zeros(5), np.full(5, -1.0), np.full(5, 1.0), 5, 50, 100)
    next(run)
    run.close()  # as the learner does once its stopping rule is met
    for _ in range(100):
        if threading.active_count() <= before:
            break
        time.sleep(0.01)
    assert threading.active_count() <= before


def test_the_learner_fits_the_same_weights_on_either_path(monkeypatch):
    from advirl.data import mean_feature_counts, sample_trajectories
    from advirl.planning import soft_value_iteration

    mdp = cliffworld()
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, 200, np.random.default_rng(0))
    mu_hats = np.stack([mean_feature_counts(mdp, demos), 0.9 * mean_feature_counts(mdp, demos)])
    learner = MaxEntIRL()
    assert lbfgsb.direct_steps_work()  # scipy 1.17's setulb: the fast path
    direct = learner.fit_many(mdp, mu_hats)
    monkeypatch.setattr(lbfgsb, "direct_steps_work", lambda: False)
    public = learner.fit_many(mdp, mu_hats)
    for a, b in zip(direct, public, strict=True):
        assert np.array_equal(a.weights, b.weights) and a.iterations == b.iterations and a.converged == b.converged


def test_a_setulb_that_is_not_the_expected_one_selects_the_public_path(monkeypatch, caplog):
    class Moved:
        @staticmethod
        def setulb(*args):
            raise TypeError("setulb() takes 14 positional arguments")

    monkeypatch.setattr(lbfgsb, "_lbfgsb", Moved)
    lbfgsb.direct_steps_work.cache_clear()
    try:
        assert not lbfgsb.direct_steps_work()
        assert "not the one of scipy 1.17" in caplog.text
    finally:
        lbfgsb.direct_steps_work.cache_clear()


# --- Hydra's override code and basic sweeper ---


@pytest.fixture(scope="module")
def hydra_env():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        master = compose("config", overrides=["+experiment=thesis_cliffworld"], return_hydra_config=True)
        yield master, GlobalHydra.instance().config_loader()


def test_composing_every_job_in_full_gives_the_derived_configs(hydra_env):
    from omegaconf import OmegaConf

    from advirl.tasks import Composer, OverrideSplitter, group_jobs

    master, loader = hydra_env
    assert hydra_adapter.CAN_DERIVE  # hydra-core 1.3.8: jobs are derived
    jobs = [
        ["delta=0.1", "seed=1", "env.rewards={goal:5}", "env=grid", "env.layout=fourrooms"],
        ["delta=0.2", "seed=2", "env.rewards={hazard:-1}", "env=grid", "env.layout=fourrooms"],
        ["epsilon=${delta}", "delta=0.3"],
    ]
    derived, full = Composer(loader, master), Composer(loader, master, derive=False)
    for task in group_jobs(jobs, 0, OverrideSplitter(loader), points_per_task=1):
        for job in task.jobs:
            a, choices_a = derived.job_config(task.signature, job)
            b, choices_b = full.job_config(task.signature, job)
            assert OmegaConf.to_container(a, resolve=True) == OmegaConf.to_container(b, resolve=True)
            assert choices_a == choices_b


@pytest.mark.parametrize(
    "arguments",
    [
        ["delta=0,0.1,0.25", "seed=range(3)"],
        ["+experiment=smoke", "epsilon=1,5", "attacker=qclp,random", "seed=4"],
        ["env.rewards={goal:5}", "delta=0.5"],
    ],
)
def test_the_public_sweeper_makes_the_basic_sweepers_jobs(arguments):
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    (basic,) = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(arguments), None)
    assert hydra_adapter.PublicSweeper.job_overrides(arguments) == basic


def test_the_public_sweeper_launches_its_jobs_in_batches(hydra_env, tmp_path):
    master, loader = hydra_env
    launched = []

    class Launcher:
        def launch(self, batch, initial_job_idx):
            launched.append((initial_job_idx, [list(job) for job in batch]))
            return []

    sweeper = hydra_adapter.PublicSweeper(max_batch_size=2)
    sweeper.config, sweeper.launcher = master.copy(), Launcher()
    sweeper.config.hydra.sweep.dir = str(tmp_path)
    sweeper.hydra_context = type("Context", (), {"config_loader": loader})()
    sweeper.sweep(["delta=0,0.5", "seed=0,1,2"])
    assert [i for i, _ in launched] == [0, 2, 4] and sum(len(b) for _, b in launched) == 6
    assert launched[0][1] == [["delta=0", "seed=0"], ["delta=0", "seed=1"]]
    assert (tmp_path / "multirun.yaml").is_file()


def test_help_is_memoised_only_when_asked():
    assert not hydra_adapter.memoise_help(["delta=0.1"])


# --- MLflow's internal modules ---


def test_artifacts_reach_a_run_on_either_path(tmp_path, monkeypatch):
    uri = tracking.resolve_uri(f"sqlite:///{tmp_path}/m.db", tmp_path, create=True)
    client = MlflowClient(uri)
    experiment = tracking.experiment_id(client, "x", uri)
    folder = tmp_path / "art"
    (folder / "figures").mkdir(parents=True)
    (folder / "config.yaml").write_text("a: 1\n")
    (folder / "figures" / "c.png").write_bytes(b"png")
    listed = []
    for public in (False, True):
        if public:  # as if MLflow moved its registry
            monkeypatch.setitem(sys.modules, "mlflow.store.artifact.artifact_repository_registry", None)
        run = client.create_run(experiment)
        mlflow_adapter.upload_artifacts(client, run.info.run_id, run.info.artifact_uri, folder, uri)
        listed.append(sorted(a.path for a in client.list_artifacts(run.info.run_id)))
    assert listed[0] == listed[1] == ["config.yaml", "figures"]


@pytest.mark.parametrize(
    "root",
    [
        "file:///tmp/mlruns/1",
        "s3://bucket/mlruns/1",
        "mlflow-artifacts:/1",
        "http://host:5000/api/2.0/mlflow-artifacts/artifacts/1?a=b",
    ],
)
def test_the_public_join_names_a_runs_folder_as_mlflow_does(root, monkeypatch):
    expected = mlflow_adapter.join_uri(root, "abc", "artifacts")
    monkeypatch.setitem(sys.modules, "mlflow.utils.uri", None)
    assert mlflow_adapter.join_uri(root, "abc", "artifacts") == expected


# --- joblib's copy of loky ---


@pytest.fixture(params=["joblib.externals.loky", "loky"])
def pool(request, monkeypatch):
    """The launcher's loky: joblib's copy, or the package it falls back to."""
    module = importlib.import_module(request.param)
    monkeypatch.setattr(loky_adapter, "loky", lambda: module)
    return module


def test_a_worker_runs_tasks_and_its_death_is_told_on_either_path(pool):
    executor = worker_executor(n_workers=2)
    try:
        pid = executor.submit(os.getpid).result(timeout=60)
        assert pid != os.getpid()
        threads = executor.submit(os.getenv, "OMP_NUM_THREADS").result(timeout=60)
        assert threads == os.environ.get("OMP_NUM_THREADS", str(max(pool.cpu_count() // 2, 1)))
        future = executor.submit(time.sleep, 60)
        time.sleep(0.2)
        os.kill(pid, signal.SIGKILL)
        done, _ = pool.wait([future], timeout=30, return_when=pool.FIRST_COMPLETED)
        assert done == {future}
        with pytest.raises(pool.BrokenProcessPool):
            future.result()
    finally:
        executor.shutdown(wait=False, kill_workers=True)


def test_loky_is_joblibs_copy_else_the_package_else_an_error_that_says_what_to_install(monkeypatch, caplog):
    loky_adapter.loky.cache_clear()
    try:
        assert loky_adapter.loky() is importlib.import_module("joblib.externals.loky")
        loky_adapter.loky.cache_clear()
        monkeypatch.setitem(sys.modules, "joblib.externals.loky", None)  # a joblib without it
        with caplog.at_level("WARNING"):
            assert loky_adapter.loky() is importlib.import_module("loky")
        assert "the loky package" in caplog.text
        loky_adapter.loky.cache_clear()
        monkeypatch.setitem(sys.modules, "loky", None)
        with pytest.raises(ImportError, match="pip install loky"):
            loky_adapter.loky()
    finally:
        loky_adapter.loky.cache_clear()
