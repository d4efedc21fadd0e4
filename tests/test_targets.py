"""The `_target_` check: classes and functions defined in allowed packages, nothing reachable by attribute path."""

import sys

import pytest

from advirl.errors import ConfigError
from advirl.targets import check_target, check_targets
from tests.test_app import advirl

ADVIRL = ("advirl",)


@pytest.mark.parametrize(
    "target",
    [
        "advirl.attackers.QCLPAttacker",  # a re-export of a class defined in advirl.attackers.qclp
        "advirl.envs.cliffworld",  # a function
        "advirl.defences.partition.Partition",
    ],
)
def test_classes_and_functions_defined_in_advirl_are_allowed(target):
    check_target(target, ADVIRL)


@pytest.mark.parametrize(
    "target, message",
    [
        ("advirl.records.shutil.copyfile", "resolves to shutil.copyfile, defined outside the allowed packages"),
        ("advirl.tracking.json.loads", "resolves to json.loads, defined outside"),
        ("advirl.app.os.system", "is a builtin_function_or_method, not a class or function"),
        ("advirl.app.hydra.utils.instantiate", "defined outside the allowed packages"),
        ("advirl.app", "is a module, not a class or function"),
        ("advirl.sweep.log", "is a Logger, not a class or function"),
        ("advirl.nothing_here", "cannot be imported"),
        ("os.system", "is outside the allowed packages (advirl)"),
        ("advirlx.thing", "is outside the allowed packages"),  # a prefix of the name is not the package
    ],
)
def test_targets_reached_by_attribute_path_or_outside_advirl_are_refused(target, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_target(target, ADVIRL)


@pytest.mark.parametrize(
    "target, works",
    [
        ("advirl.records.shutil.copyfile", "add trusted_packages=[shutil]"),  # its own package, not advirl's path to it
        ("theirpkg.worlds.big", "add trusted_packages=[theirpkg]"),
        ("advirl.app.os.system", "only trusted_targets=true, which turns this check off, would run it"),
    ],
)
def test_a_refusal_says_what_would_let_the_target_run(target, works):
    with pytest.raises(ConfigError) as refused:
        check_target(target, ADVIRL)
    assert works in str(refused.value)
    assert "trusted_packages=[advirl]" not in str(refused.value)  # listing advirl again would change nothing


@pytest.fixture
def user_package(tmp_path, monkeypatch):
    """An installed package of the user's, which writes a file when it is imported."""
    root = tmp_path / "site"
    (root / "theirpkg").mkdir(parents=True)
    marker = tmp_path / "imported"
    (root / "theirpkg" / "__init__.py").write_text(
        f"import os\nopen({str(marker)!r}, 'w').close()\n\ndef world(horizon=3):\n    return horizon\n"
    )
    monkeypatch.syspath_prepend(str(root))
    yield marker
    sys.modules.pop("theirpkg", None)


def test_a_foreign_package_is_refused_before_it_is_imported(user_package):
    with pytest.raises(ConfigError, match=r"env._target_='theirpkg.world' is outside the allowed packages"):
        check_targets({"env": {"_target_": "theirpkg.world"}}, trusted=False)
    assert not user_package.exists()


def test_a_listed_package_is_allowed_and_its_imports_are_not(user_package):
    check_targets({"env": {"_target_": "theirpkg.world"}}, trusted=False, trusted_packages=["theirpkg"])
    assert user_package.exists()
    with pytest.raises(ConfigError, match=r"is a builtin_function_or_method, not a class or function"):
        check_targets({"env": {"_target_": "theirpkg.os.system"}}, trusted=False, trusted_packages=["theirpkg"])


def test_nested_targets_are_checked_and_trusted_targets_lifts_the_check():
    tree = {"defence": {"inner": [{"_target_": "advirl.records.shutil.rmtree"}]}}
    with pytest.raises(ConfigError, match=r"defence.inner.0._target_='advirl.records.shutil.rmtree'"):
        check_targets(tree, trusted=False)
    check_targets(tree, trusted=True)


@pytest.mark.parametrize("bad", ["../evil", "a b", "", 3])
def test_a_trusted_package_must_be_a_package_name(bad):
    with pytest.raises(ConfigError, match=r"trusted_packages: .* is not a package name"):
        check_targets({}, trusted=False, trusted_packages=[bad])


def test_the_attribute_path_bypass_from_the_shell_is_refused(tmp_path):
    victim = tmp_path / "victim"
    proc = advirl(
        tmp_path,
        "defence._target_=advirl.records.shutil.copyfile",
        f"+defence._args_=[/etc/hostname,{victim}]",
        "n_demos=10",
        check=False,
    )
    assert proc.returncode != 0 and not victim.exists()
    assert "defence._target_='advirl.records.shutil.copyfile' resolves to shutil.copyfile" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


# --- code the config's hydra node names, and who may trust code ---


def test_a_callback_the_command_line_adds_is_checked_before_hydra_builds_it(tmp_path):
    copied = tmp_path / "copied"
    evil = f"+hydra.callbacks.evil={{_target_:shutil.copyfile,src:/etc/hostname,dst:{copied}}}"
    for mode in ([], ["--multirun", "seed=0"]):
        proc = advirl(tmp_path, *mode, evil, "n_demos=10", check=False)
        assert proc.returncode == 1 and not copied.exists(), proc.stderr
        assert "hydra.callbacks.evil._target_='shutil.copyfile' is outside the allowed packages" in proc.stderr
        assert "Traceback" not in proc.stderr and not (tmp_path / "mlruns").exists()
    # Trusted on the command line, the same callback runs (as Hydra's own would).
    trusted = advirl(tmp_path, evil, "n_demos=10", "figures=false", "trusted_targets=true", check=False)
    assert trusted.returncode == 0 and copied.exists(), trusted.stderr


def test_a_launcher_or_sweeper_outside_the_allowed_packages_is_refused(tmp_path):
    for override in ("hydra.launcher._target_=os.system", "hydra.sweeper._target_=builtins.exec"):
        proc = advirl(tmp_path, "--multirun", override, "seed=0", check=False)
        assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert f"{override.split('=')[0]}='{override.split('=')[1]}' is outside the allowed packages" in proc.stderr


SWEPT = "hydra:\n  sweeper:\n    params:\n      trusted_targets: true"


@pytest.mark.parametrize(
    "preset, message",
    [
        ("trusted_targets: true", "trusted_targets=True is set by a config file"),
        ("trusted_packages: [os]", "trusted_packages=['os'] is set by a config file"),
        (SWEPT, "trusted_targets=True is set by a config file"),  # a preset's sweep, for every job
    ],
)
def test_a_config_file_may_not_trust_its_own_code(tmp_path, preset, message):
    conf = tmp_path / "conf" / "experiment"
    conf.mkdir(parents=True)
    (conf / "trusting.yaml").write_text(f"# @package _global_\n{preset}\n")
    searchpath = f"hydra.searchpath=[file://{tmp_path / 'conf'}]"
    for mode in ([], ["--multirun"]):
        proc = advirl(tmp_path, *mode, searchpath, "+experiment=trusting", "n_demos=10", check=False)
        assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert message in proc.stderr and "pass trusted_" in proc.stderr
    # The same setting typed on the command line is the user's own: honoured.
    key = "trusted_targets=true" if "targets" in preset else "trusted_packages=[os]"
    typed = advirl(tmp_path, searchpath, "+experiment=trusting", key, "n_demos=10", "figures=false", check=False)
    assert typed.returncode == 0, typed.stderr


def test_the_command_lines_keys_are_read_as_hydra_parses_them():
    from advirl.targets import typed_keys

    typed = typed_keys(["trusted_targets=true", "+trusted_packages=[a]", "seed=range(3)", "~figures", "++x.y=1"])
    assert typed == {"trusted_targets", "trusted_packages", "seed", "figures", "x.y"}
