"""A user's own package (examples/extension) adds a world and an attacker without forking advirl."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.shared import shared
from tests.test_app import runs

REPO = Path(__file__).resolve().parents[1]
FAST = ["n_demos=40", "evaluator.n_eval=5", "figures=false", "tracking.report=false"]
RING = ["env=ring", "attacker=worst_mixture", "epsilon=2"]


@shared
def installed(tmp_path_factory):
    """examples/extension installed (not editable) into a folder of its own."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "--target",
            str(target),
            str(REPO / "examples" / "extension"),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return target


def _advirl(cwd, site, *args):
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(
        [sys.executable, "-m", "advirl", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def test_the_ring_world_and_its_attacker_keep_the_rules(installed, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    from ringworld import WorstMixtureAttacker, ring

    from advirl.data import mean_feature_counts, sample_trajectories
    from advirl.planning import occupancy, policy_return, soft_value_iteration

    mdp = ring(size=6, horizon=8)
    assert np.allclose(mdp.dense_transitions().sum(axis=2), 1.0)
    expert = soft_value_iteration(mdp).policy
    mu = mean_feature_counts(mdp, sample_trajectories(mdp, expert, 500, np.random.default_rng(0)))
    found = WorstMixtureAttacker().attack(mdp, mu, 2.0, expert_policy=expert)
    assert found.distance <= 2.0 + 1e-12  # inside the budget, bisection stops inside it
    assert found.true_return < policy_return(mdp, expert)  # it moved towards the worst policy
    D = occupancy(mdp, found.policy)[0]
    assert np.allclose(D.sum(axis=1), 1.0)  # a probability at every step
    with pytest.raises(ValueError, match="ring: size must be >= 3"):
        ring(size=2)


@pytest.mark.slow
def test_an_installed_extension_runs_once_trusted_and_its_edits_rerun_its_points(installed, tmp_path):
    refused = _advirl(tmp_path, installed, *FAST, *RING)
    assert refused.returncode == 1 and "Traceback" not in refused.stderr
    assert "env._target_='ringworld.ring' is outside the allowed packages (advirl)" in refused.stderr
    sweep = ["--multirun", *FAST, *RING, "trusted_packages=[ringworld]", "seed=0,1", "delta=0,0.5"]
    first = _advirl(tmp_path, installed, *sweep)
    assert first.returncode == 0, first.stderr[-2000:]
    children = [r for r in runs(tmp_path) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 4 and {r.data.tags["env"] for r in children} == {"ring8"}
    assert {r.data.tags["attacker"] for r in children} == {"worst_mixture"}
    assert "4 points (0 already FINISHED)" in first.stdout
    # The same command skips them; an edit of the extension's code runs them again.
    assert "4 points (4 already FINISHED) in 0 tasks" in _advirl(tmp_path, installed, *sweep).stdout
    source = installed / "ringworld" / "__init__.py"
    source.write_text(source.read_text() + "\n# an edit\n")
    assert "4 points (0 already FINISHED)" in _advirl(tmp_path, installed, *sweep).stdout
