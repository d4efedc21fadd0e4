"""The launchers' configs: each composes, takes its settings from the shell, and says what is wrong.

The sweeps themselves run in tests/test_reliability.py (local) and tests/test_cluster_slurm.py / _ray.py
(a real SLURM cluster, Ray cluster and tracking server).
"""

import importlib.util
import shutil

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from advirl.app import CONF_DIR


def launcher(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
    return cfg.hydra.launcher


def test_the_slurm_launcher_takes_its_settings_and_hands_them_to_submitit():
    pytest.importorskip("submitit")
    if shutil.which("srun") is None:  # submitit's SlurmExecutor refuses to start without it
        pytest.skip("srun is not installed (.ci/run installs slurm-wlm)")
    cfg = launcher(
        "hydra/launcher=slurm",
        "hydra.launcher.partition=cpu",
        "hydra.launcher.timeout_min=30",
        "hydra.launcher.cpus_per_task=2",
        "hydra.launcher.mem_gb=3",
        "hydra.launcher.array_parallelism=7",
        "hydra.launcher.seeds_per_task=2",
        "hydra.sweep.dir=/tmp/advirl-test-sweep",
    )
    assert cfg._target_.endswith("cluster.SlurmLauncher")
    made = instantiate(cfg)
    assert (made.seeds_per_task, made.points_per_task, made.engine.workers()) == (2, None, 7)
    parameters = made.engine._executor()._executor.parameters  # what sbatch is given
    assert parameters["partition"] == "cpu" and parameters["time"] == 30 and parameters["cpus_per_task"] == 2
    assert parameters["mem"] == "3GB" and parameters["array_parallelism"] == 7


def test_submitit_local_and_ray_are_advirls_task_launchers_not_the_plugins():
    local = launcher("hydra/launcher=submitit_local")
    if importlib.util.find_spec("submitit") is None:  # without the cluster extra: say what to install
        with pytest.raises(Exception, match=r"pip install 'advirl\[cluster\]'"):
            instantiate(local)
    else:  # hydra-submitit-launcher registers its own submitit_local (one job a point); ours wins
        assert local._target_.endswith("cluster.SubmititLocalLauncher")
    cfg = launcher(
        "hydra/launcher=ray", "hydra.launcher.ray.init.address=ray://head:10001", "hydra.launcher.ray.remote.num_cpus=2"
    )
    assert cfg._target_.endswith("cluster.RayLauncher")
    made = instantiate(cfg)
    assert made.engine.init == {"address": "ray://head:10001"}
    assert made.engine.remote == {"num_cpus": 2, "max_retries": 0}  # a dead worker's task is not run twice


def test_a_dashboard_url_as_the_ray_address_is_refused_with_the_fix():
    cfg = launcher("hydra/launcher=ray", "hydra.launcher.ray.init.address=http://head:8265")
    with pytest.raises(Exception, match=r"hydra.launcher.ray.init.address.*dashboard.*ray://host:10001"):
        instantiate(cfg)


@pytest.mark.parametrize("name", ["advirl", "slurm", "submitit_local", "ray"])
@pytest.mark.parametrize(
    "setting, value, message",
    [
        ("seeds_per_task", 0, "seeds_per_task: must be >= 1"),
        ("points_per_task", 0, "points_per_task: must be >= 1 or null"),
    ],
)
def test_a_bad_task_setting_names_itself(name, setting, value, message):
    if name in ("slurm", "submitit_local"):
        pytest.importorskip("submitit")
    cfg = launcher(f"hydra/launcher={name}", f"hydra.launcher.{setting}={value}")
    with pytest.raises(Exception, match=f"hydra.launcher.{message}"):
        instantiate(cfg)
