"""Fast feedback: help and bad input are answered without importing the heavy libraries.

No timings are asserted (the machine is shared); the budget is guarded by what the
process imports, read from ``python -X importtime``. ``scripts/bench.py`` times it.
"""

import os
import subprocess
import sys

import pytest

from advirl import tracking

#: Imported only once a point is computed or logged, never to answer help or a bad value.
HEAVY = ("mlflow", "cvxpy", "matplotlib", "seaborn", "pandas", "torch", "joblib")


def imported(tmp_path, *args):
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "advirl", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "HYDRA_FULL_ERROR": "0"},
    )
    modules = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    messages = [line for line in proc.stderr.splitlines() if not line.startswith("import time:")]
    return proc, {m.split(".")[0] for m in modules}, "\n".join(messages)


@pytest.mark.parametrize(
    "args, exit_code, message",
    [
        (["--help"], 0, ""),
        (["--cfg", "job"], 0, ""),
        (["delt=0.2"], 1, "Could not override 'delt'"),
        (["env=moon"], 1, "Could not find 'env/moon'"),
        (["delta=1.5"], 1, "delta=1.5: the contamination ratio must lie in [0, 1]"),
        (["seed=-1"], 1, "seed=-1: the seed must be a non-negative integer"),
        (["env=grid"], 1, "env.layout: no value given"),
    ],
)
def test_help_and_bad_input_leave_the_heavy_libraries_unimported(tmp_path, args, exit_code, message):
    proc, modules, stderr = imported(tmp_path, *args)
    assert proc.returncode == exit_code, stderr
    assert message in stderr + proc.stdout
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    assert not (tmp_path / "mlruns" / "mlflow.db").exists() and not (tmp_path / "mlruns" / "cache").exists()


def test_the_import_probe_sees_the_heavy_libraries_of_a_real_run(tmp_path):
    # The same probe on a run that computes and logs a point does see them: the test above can fail.
    tracking.empty_store()  # made once per machine, by MLflow itself; a run then copies it
    proc, modules, stderr = imported(tmp_path, "n_demos=20", "evaluator.n_eval=5", "figures=false")
    assert proc.returncode == 0, stderr
    assert {"cvxpy", "joblib"} <= modules
    # On a SQLite store the run, its experiment included, is written without MLflow or SQLAlchemy.
    assert not modules & {"mlflow", "sqlalchemy"}, sorted(modules & {"mlflow", "sqlalchemy"})


def test_a_sweeps_launcher_on_sqlite_imports_neither_mlflow_nor_sqlalchemy(tmp_path):
    # Its parent run, the running-sweep check, the counts and the end go straight into the tables.
    tracking.empty_store()
    sweep = ["--multirun", "n_demos=20", "evaluator.n_eval=5", "figures=false", "tracking.report=false", "seed=0,1"]
    proc, modules, stderr = imported(tmp_path, *sweep)
    assert proc.returncode == 0, stderr
    assert "2 finished" in proc.stdout and not modules & {"mlflow", "sqlalchemy"}


DRIVER = (
    "import sys; from advirl.adapters.hydra import hide_groups, memoise_help; hide_groups('schema'); "
    "{apply}from advirl.app import main; main()"
)


@pytest.mark.parametrize("flag", ["--help", "--hydra-help"])
def test_the_help_speedup_prints_hydras_own_text(tmp_path, flag):
    def text(apply):
        code = DRIVER.format(apply="memoise_help(sys.argv[1:]); " if apply else "")
        proc = subprocess.run(
            [sys.executable, "-c", code, flag], cwd=tmp_path, capture_output=True, text=True, timeout=120, check=True
        )
        return proc.stdout

    stock, fast = text(False), text(True)
    assert fast == stock
    # The text lists config groups (the part the speed-up memoises): the app's or Hydra's own.
    assert ("env: cliffworld, fourrooms, grid" if flag == "--help" else "hydra/launcher: ") in stock


def test_help_says_what_advirl_is_and_lists_only_real_members(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "advirl", "--help"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0
    assert proc.stdout.startswith("advirl: poisoning attacks on Maximum Entropy inverse reinforcement learning")
    assert "powered by Hydra" not in proc.stdout and "schema" not in proc.stdout
    groups = proc.stdout[proc.stdout.index("== Configuration groups ==") : proc.stdout.index("== Config ==")]
    assert "attacker: learner_aware, none, qclp, qclp_tau0.1, qclp_tau1, random, split\n" in groups
    # A schema is no member: it cannot be selected, and the refusal lists the real ones.
    picked = subprocess.run(
        [sys.executable, "-m", "advirl", "attacker=schema_qclp"], cwd=tmp_path, capture_output=True, text=True
    )
    assert picked.returncode == 1 and "Could not find 'attacker/schema_qclp'" in picked.stderr
    assert "schema_" not in picked.stderr.split("Available options in 'attacker':")[1]
