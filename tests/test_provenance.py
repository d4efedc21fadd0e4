"""Resume and cache keys: they change with the world's content and the code, and only then."""

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from advirl import provenance
from advirl.envs import gridworld
from advirl.provenance import code_fingerprint, source_fingerprint
from advirl.tracking import config_hash

PACKAGE = Path(__file__).resolve().parents[1] / "advirl"


def test_source_fingerprint_follows_every_edit(tmp_path):
    tree = tmp_path / "advirl"
    shutil.copytree(PACKAGE, tree, ignore=shutil.ignore_patterns("__pycache__"))
    before = source_fingerprint([tree])
    helper = tree / "data.py"
    original = helper.read_text()
    helper.write_text(original + "\n# an edit\n")
    assert source_fingerprint([tree]) != before
    helper.write_text(original)
    assert source_fingerprint([tree]) == before
    (tree / "envs" / "layouts" / "extra.txt").write_text("#S G#\n")
    assert source_fingerprint([tree]) != before


def test_config_hash_covers_config_world_and_code():
    config = {"delta": 0.1, "env": {"layout": "map.txt"}, "tracking": {"uri": "a"}, "figures": True}
    base = config_hash(config, "world-1", "code-1")
    assert config_hash({**config, "delta": 0.2}, "world-1", "code-1") != base
    assert config_hash(config, "world-2", "code-1") != base
    assert config_hash(config, "world-1", "code-2") != base
    # Keys that cannot change the numbers do not change the hash.
    assert config_hash({**config, "tracking": {"uri": "b"}, "figures": False}, "world-1", "code-1") == base


def test_the_world_fingerprint_sees_a_map_edited_in_place(tmp_path):
    path = tmp_path / "map.txt"
    path.write_text("#####\n#S.G#\n#####\n")
    first = gridworld(str(path)).fingerprint()
    assert gridworld(str(path)).fingerprint() == first
    path.write_text("######\n#S..G#\n######\n")
    assert gridworld(str(path)).fingerprint() != first


def test_code_fingerprint_is_the_same_in_a_fresh_process_and_follows_library_versions(monkeypatch):
    # A launcher and its workers must agree on it (resume compares their hashes).
    script = "from advirl.provenance import code_fingerprint; print(code_fingerprint())"
    fresh = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
    assert len(fresh) == 16 and code_fingerprint() == fresh
    real = provenance._version
    monkeypatch.setattr(provenance, "_version", lambda name: "0.0.1" if name == "clarabel" else real(name))
    code_fingerprint.cache_clear()
    try:
        assert code_fingerprint() != fresh  # another solver version: other numbers, another fingerprint
    finally:
        monkeypatch.undo()
        code_fingerprint.cache_clear()
    assert code_fingerprint() == fresh


PROBE = textwrap.dedent("""
    import json, sys
    from advirl.attackers import NoAttacker
    from advirl.cache import cached
    from advirl.envs import cliffworld
    from advirl.experiment import demonstrations
    memo = cached(demonstrations, sys.argv[1])
    args = (cliffworld(), NoAttacker(), 1.0, 50, 0, 1.0)
    hit = bool(memo.check_call_in_cache(*args))
    print(json.dumps({"hit": hit, "mu": float(memo(*args).mu_expert.sum())}))
""")


@pytest.mark.slow
def test_editing_a_called_module_invalidates_the_cache(tmp_path):
    # A copy of the package, first on the path, whose sampler's callee we then edit.
    src = tmp_path / "src"
    shutil.copytree(PACKAGE, src / "advirl", ignore=shutil.ignore_patterns("__pycache__"))
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)

    def call():
        out = subprocess.run(
            [sys.executable, str(probe), str(tmp_path / "cache")],
            capture_output=True,
            text=True,
            env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"},
            timeout=300,
            check=True,
        )
        return json.loads(out.stdout.strip().splitlines()[-1])

    cold, warm = call(), call()
    assert (cold["hit"], warm["hit"]) == (False, True) and cold["mu"] == warm["mu"]
    data = src / "advirl" / "data.py"
    edited = data.read_text().replace(
        "return np.asarray(state_visits(mdp, traj).mean(axis=0)).ravel() @ mdp.features",
        "return 2 * (np.asarray(state_visits(mdp, traj).mean(axis=0)).ravel() @ mdp.features)",
    )
    assert edited != data.read_text()
    data.write_text(edited)
    after = call()
    assert after["hit"] is False and after["mu"] == pytest.approx(2 * cold["mu"])


def test_every_delta_free_value_is_in_the_cache_key(tmp_path):
    from advirl.attackers import RandomAttacker
    from advirl.cache import cached
    from advirl.envs import cliffworld
    from advirl.experiment import demonstrations

    memo = cached(demonstrations, tmp_path)
    base = dict(mdp=cliffworld(), attacker=RandomAttacker(), epsilon=1.0, n_demos=50, seed=0, expert_alpha=1.0)

    def hit(**change):
        args = {**base, **change}
        found = memo.check_call_in_cache(**args)
        memo(**args)
        return found

    assert (hit(), hit()) == (False, True)
    for change in [
        dict(mdp=cliffworld(horizon=8)),
        dict(mdp=cliffworld(fail_p=0.2)),
        dict(n_demos=60),
        dict(expert_alpha=0.5),
        dict(epsilon=2.0),
        dict(seed=1),
        dict(attacker=RandomAttacker(mode="random_objective")),
        dict(attacker=RandomAttacker(solver_options={"max_iter": 500})),
    ]:
        assert hit(**change) is False, change
