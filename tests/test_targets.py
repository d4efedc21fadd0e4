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
