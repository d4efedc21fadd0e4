"""Every `python -m advirl …` command in the README and the docs composes as written, and every
`python -m advirl.report …` command parses."""

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from advirl.adapters.hydra import PublicSweeper
from advirl.app import CONF_DIR
from advirl.report.__main__ import parser as report_parser

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
EXTENSION_CONF = REPO / "examples" / "extension" / "ringworld" / "conf"


def _commands() -> list[tuple[str, str]]:
    """``(where, command)`` of each ``python -m advirl`` line of a code block (continuations joined)."""
    found = []
    for page in PAGES:
        in_code, joined = False, ""
        for number, line in enumerate(page.read_text().splitlines(), 1):
            if line.lstrip().startswith("```"):
                in_code = not in_code
                continue
            if not in_code:
                continue
            joined += line.rstrip()
            if joined.endswith("\\"):
                joined = joined[:-1] + " "
                continue
            command, joined = joined.split(" #")[0].strip(), ""  # a trailing comment is not an argument
            if command.startswith("python -m advirl"):
                found.append((f"{page.relative_to(REPO)}:{number}", command))
    return found


ALL = _commands()
COMMANDS = [(where, c) for where, c in ALL if c.split()[2] == "advirl"]
REPORTS = [(where, c) for where, c in ALL if c.split()[2] == "advirl.report"]


def test_the_docs_hold_the_commands_to_check():
    assert len(COMMANDS) >= 20 and len(REPORTS) >= 5
    assert len(COMMANDS) + len(REPORTS) == len(ALL)  # no other module's command slips through
    assert any("--multirun" in c for _, c in COMMANDS) and any("hydra/launcher=slurm" in c for _, c in COMMANDS)


def guide_package(root: Path) -> Path:
    """The extender's guide's examples (docs/extending.md, "The four contracts") written out as
    the package ``mypkg`` under ``root``: its Python blocks as ``mypkg/__init__.py``, each YAML
    block at the path its first line names."""
    guide = (REPO / "docs" / "extending.md").read_text()
    section = guide[guide.index("## The four contracts") : guide.index("## A worked example")]
    blocks = re.findall(r"```(python|yaml)\n(.*?)```", section, flags=re.S)
    package = root / "mypkg"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("\n\n".join(code for kind, code in blocks if kind == "python"))
    for code in (code for kind, code in blocks if kind == "yaml"):
        path = root / code.splitlines()[0].removeprefix("# ")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(code)
    return package


@pytest.mark.parametrize("where, command", COMMANDS, ids=[where for where, _ in COMMANDS])
def test_a_documented_command_composes(where, command, tmp_path):
    arguments = [a for a in shlex.split(command)[3:] if a not in ("--multirun", "-m")]
    if "trusted_packages=[mypkg]" in arguments:  # the extender's guide's package, written out
        conf = guide_package(tmp_path) / "conf"
        arguments = [f"hydra.searchpath=[file://{conf}]" if a.startswith("hydra.searchpath=") else a for a in arguments]
    if "--cfg" in arguments or "--help" in arguments or "-h" in arguments:
        arguments = [a for a in arguments if not a.startswith("-") and a not in ("job", "hydra", "all")]
    if any(a in ("hydra/launcher=slurm", "hydra/launcher=submitit_local") for a in arguments) and (
        importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None
    ):
        pytest.skip("the cluster extra (hydra-submitit-launcher) is not installed")
    if any("ringworld" in a for a in arguments):  # the example extension, from its source folder
        arguments.append(f"hydra.searchpath=[file://{EXTENSION_CONF}]")
    (first_job, *_) = PublicSweeper.job_overrides(arguments)  # a sweep: its first point
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=first_job, return_hydra_config=True)
    for override in first_job:  # each key it sets is in the config it composes
        key = override.partition("=")[0]
        if re.fullmatch(r"[a-z_][\w.]*", key) and not key.startswith("hydra"):
            assert OmegaConf.select(cfg, key) is not None, (where, override)


@pytest.mark.parametrize("where, command", REPORTS, ids=[where for where, _ in REPORTS])
def test_a_documented_report_command_parses(where, command):
    args = report_parser().parse_args(shlex.split(command)[3:])
    assert args.experiment, where


def test_the_ray_token_steps_work_as_written(tmp_path):
    """The clusters guide's token steps, run as written (all but `ray start`) in a fresh home."""
    ray = Path(sys.executable).with_name("ray")
    if not ray.exists():
        if os.environ.get("ADVIRL_REQUIRE_CLUSTER") == "1":
            pytest.fail("ray is not installed (the cluster extra)")
        pytest.skip("ray is not installed (the cluster extra)")
    guide = (REPO / "docs" / "guide" / "clusters.md").read_text()
    block = next(b for b in guide.split("```bash")[1:] if "ray get-auth-token" in b).split("```")[0]
    steps = [line.split(" #")[0] for line in block.strip().splitlines() if not line.startswith("ray start")]
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")} | {"HOME": str(tmp_path)}
    env["PATH"] = f"{ray.parent}:{env['PATH']}"
    done = subprocess.run(
        ["bash", "-ec", "\n".join([*steps, "ray get-auth-token"])], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    token = (tmp_path / ".ray" / "auth_token").read_text().strip()
    assert len(token) >= 32 and token in done.stdout


def test_the_extenders_guide_examples_keep_their_contracts_and_run_a_point(tmp_path):
    """Each example of docs/extending.md keeps the contract the guide states for it, and the
    four together run a point from the command line, as the guide's last command does."""
    guide_package(tmp_path)
    sys.path.insert(0, str(tmp_path))
    try:
        import mypkg
    finally:
        sys.path.remove(str(tmp_path))
    from advirl.data import sample_trajectories
    from advirl.planning import feature_expectation, occupancy, soft_value_iteration

    mdp = mypkg.corridor(length=5, horizon=6)
    P = mdp.transitions.toarray().reshape(mdp.n_states, mdp.n_actions, mdp.n_states)
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    with pytest.raises(ValueError, match=r"env\.length: a corridor needs at least 2 cells, got 1"):
        mypkg.corridor(length=1)
    expert = soft_value_iteration(mdp, mdp.reward).policy
    mu_expert = feature_expectation(mdp, expert)
    for epsilon in (0.0, 100.0):  # the uniform policy is out of reach, then within it
        result = mypkg.UniformIfStealthy().attack(mdp, mu_expert, epsilon, expert_policy=expert)
        assert result.distance <= epsilon + 1e-9 and result.policy.shape == expert.shape
        np.testing.assert_allclose(result.policy.sum(axis=2), 1.0)
    assert result.status == "optimal" and np.allclose(result.policy, 1 / mdp.n_actions)
    demos = sample_trajectories(mdp, expert, 40, np.random.default_rng(0))
    learned = mypkg.FeatureWeights().fit(mdp, mu_expert, demos)
    assert learned.weights.shape == (mdp.n_features,) and np.isclose(np.linalg.norm(learned.weights), 1.0)
    np.testing.assert_allclose(learned.reward, mdp.features @ learned.weights)
    estimate, kept = mypkg.NearMedianFilter(keep=0.5).learner_input(mdp, demos, np.random.default_rng(1))
    assert kept.sum() == 20 and estimate.shape == (mdp.n_features,)
    assert np.isclose(estimate.sum(), occupancy(mdp, expert)[0].sum())  # a mean of real counts: T visits
    with pytest.raises(ValueError, match=r"defence.keep: .* \(0, 1\], got 0"):
        mypkg.NearMedianFilter(keep=0)

    guide = (REPO / "docs" / "extending.md").read_text()
    command = next(c for _, c in COMMANDS if "trusted_packages=[mypkg]" in c)
    arguments = [a.replace("$PWD", str(tmp_path)) for a in shlex.split(command)[3:]]
    assert "hydra.searchpath=[file://$PWD/mypkg/conf]" in guide
    done = subprocess.run(
        [sys.executable, "-m", "advirl", *arguments, "n_demos=40", "figures=false"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=os.environ | {"PYTHONPATH": str(tmp_path)},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "return_deployed" in done.stdout
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}")
    (run,) = mlflow.search_runs(experiment_names=["advirl"], output_format="list")
    assert run.info.status == "FINISHED" and run.data.tags["env"] == "corridor6"
    assert (run.data.tags["attacker"], run.data.tags["learner"], run.data.tags["defence"]) == (
        "uniform_if_stealthy",
        "feature_weights",
        "near_median",
    )
