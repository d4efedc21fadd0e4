"""advirl as a package: the wheel carries the configs and plugins, and runs from any folder."""

import os
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from tests.shared import shared

REPO = Path(__file__).resolve().parents[1]
FAST = ["n_demos=30", "evaluator.n_eval=5", "figures=false", "tracking.report=false"]


def test_the_package_reaches_the_top_level_configs():
    from advirl.app import CONF_DIR

    link = REPO / "advirl" / "conf"
    assert link.is_symlink() and link.resolve() == REPO / "conf"  # one source of the configs
    assert Path(CONF_DIR).resolve() == REPO / "conf"
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    depth = max(len(p.relative_to(REPO / "conf").parts) for p in (REPO / "conf").rglob("*.yaml"))
    assert {f"conf/{'*/' * k}*.yaml" for k in range(depth)} <= set(setuptools["package-data"]["advirl"])


@shared
def wheel_venv(tmp_path_factory):
    """A fresh venv with the built wheel installed (not editable). Its dependencies come from
    the project's environment through a path file, so the test needs no download: path
    files are read only in a site folder itself, so the project's editable hook stays off."""
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(REPO)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = dist.glob("advirl-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(site, "project-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([python, "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True, timeout=300)
    return python, wheel


@pytest.mark.slow
def test_the_wheel_holds_the_configs_and_the_plugins(wheel_venv):
    import zipfile

    _, wheel = wheel_venv
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {
        "advirl/conf/config.yaml",
        "advirl/conf/env/fourrooms.yaml",
        "advirl/envs/layouts/fourrooms.txt",
        "advirl/conf/experiment/thesis_cliffworld.yaml",
        "hydra_plugins/advirl_launcher/launcher.py",
        "hydra_plugins/advirl_sweeper/sweeper.py",
    }
    assert shipped <= names
    assert not any(name.startswith(("conf/", "tests/")) for name in names)


@pytest.mark.slow
def test_the_installed_wheel_runs_a_point_and_a_sweep_from_any_folder(wheel_venv, tmp_path):
    python, _ = wheel_venv
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    probe = "import advirl, advirl.app; print(advirl.__file__, advirl.app.CONF_DIR)"
    where = subprocess.run(
        [python, "-c", probe], capture_output=True, text=True, check=True, cwd=tmp_path, env=env
    ).stdout.split()
    venv = str(python.parent.parent)
    assert all(path.startswith(venv) for path in where), where  # the wheel's files, not the checkout's
    one = subprocess.run(
        [python, "-m", "advirl", *FAST], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300
    )
    assert one.returncode == 0, one.stderr[-2000:]
    assert "return_deployed" in one.stdout
    sweep = subprocess.run(
        [python, "-m", "advirl", "--multirun", *FAST, "seed=0,1", "delta=0,0.5"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    assert sweep.returncode == 0, sweep.stderr[-2000:]
    assert "sweep done: 4 n_finished, 0 n_failed, 0 n_skipped, 0 n_lost, 4 n_jobs" in sweep.stdout
    assert (tmp_path / "mlruns" / "mlflow.db").is_file()
    # The report command ships in the wheel: its help, then the report of that sweep.
    helped = subprocess.run(
        [python, "-m", "advirl.report", "--help"], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert helped.returncode == 0 and "usage: python -m advirl.report" in helped.stdout and "--sweep" in helped.stdout
    report = subprocess.run(
        [python, "-m", "advirl.report", "--experiment", "advirl", "--out", "report"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    assert report.returncode == 0, report.stderr[-2000:]
    assert (
        tmp_path / "report" / "claims.md"
    ).is_file() and "all 5 FINISHED points" in report.stderr  # the single run, and the sweep's 4
