"""Clarabel's KKT solver: QDLDL for small programs, MKL's Pardiso for large ones where installed."""

import ctypes
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from advirl.attackers import QCLPAttacker, kkt, support
from advirl.attackers.base import polytope
from advirl.attackers.support import solve_on_support
from advirl.envs import open_grid
from tests.test_attackers import TIGHT, _expert_data, _flow_residual


@pytest.fixture
def fresh_lookup():
    """:func:`kkt.pardiso_available` recomputed in the test, and again after it."""
    kkt.pardiso_available.cache_clear()
    yield
    kkt.pardiso_available.cache_clear()


@pytest.fixture(scope="module")
def pardiso():
    """Skip where MKL is not installed; ``.ci/run`` installs it and sets ``ADVIRL_REQUIRE_PARDISO=1``
    so that a broken loader fails there instead."""
    if not kkt.pardiso_available():
        if os.environ.get("ADVIRL_REQUIRE_PARDISO") == "1":
            pytest.fail("MKL's Pardiso did not load; install the `scale` extra")
        pytest.skip("MKL is not installed (the `scale` extra)")


@pytest.mark.parametrize("available, expected", [(True, "mkl"), (False, "qdldl")])
def test_the_programs_size_chooses_the_kkt_solver_unless_the_options_do(monkeypatch, available, expected):
    monkeypatch.setattr(kkt, "pardiso_available", lambda: available)
    large = kkt.PARDISO_MIN_VARS
    assert kkt.clarabel_options("CLARABEL", {"max_iter": 50}, large - 1) == {
        "direct_solve_method": "qdldl",
        "max_iter": 50,
    }
    assert kkt.clarabel_options("CLARABEL", {}, large) == {"direct_solve_method": expected}
    assert kkt.clarabel_options("CLARABEL", {"direct_solve_method": "faer"}, large) == {"direct_solve_method": "faer"}
    assert kkt.clarabel_options("SCS", {"eps": 1e-6}, large) == {"eps": 1e-6}


def test_pardiso_is_available_exactly_where_the_mkl_wheel_is_installed():
    # Only on the platforms the `scale` extra installs it for (pyproject.toml).
    import platform
    from importlib import metadata

    try:
        metadata.version("mkl")
        installed = sys.platform == "linux" and platform.machine() == "x86_64"
    except metadata.PackageNotFoundError:
        installed = False
    kkt.pardiso_available.cache_clear()
    try:
        assert kkt.pardiso_available() == installed
    finally:
        kkt.pardiso_available.cache_clear()


def test_without_mkl_every_program_uses_qdldl(monkeypatch, tmp_path, fresh_lookup):
    monkeypatch.setattr(kkt.sys, "prefix", str(tmp_path))  # an environment whose lib/ has no libmkl_rt
    assert not kkt.pardiso_available()
    assert kkt.direct_solve_method(10**9) == "qdldl"


def test_asking_for_pardiso_where_it_does_not_load_names_the_fix(monkeypatch, tmp_path, fresh_lookup):
    monkeypatch.setattr(kkt.sys, "prefix", str(tmp_path))
    with pytest.raises(ValueError, match=r"direct_solve_method=mkl: .* install the `scale` extra"):
        QCLPAttacker(solver_options={"direct_solve_method": "mkl"})
    QCLPAttacker(solver="SCS", solver_options={"direct_solve_method": "mkl"})  # not Clarabel's setting there


def test_a_fresh_process_asked_for_pardiso_sets_it_up_itself(pardiso):
    # As a sweep's worker does: the attacker comes unpickled, so only its solve can set MKL up.
    script = """
import pickle, sys
import numpy as np
from advirl.attackers import QCLPAttacker
from advirl.envs import open_grid
attacker = pickle.loads(sys.stdin.buffer.read())
mdp = open_grid(6, horizon=12)
print(attacker.attack(mdp, np.full(mdp.n_features, 0.3), 3.0).objective)
"""
    attacker = QCLPAttacker(method="conic", solver_options={"direct_solve_method": "mkl"})
    env = {k: v for k, v in os.environ.items() if k != "MKL_PARDISO_PATH"}  # as this process had it before
    done = subprocess.run(
        [sys.executable, "-c", script], input=pickle.dumps(attacker), capture_output=True, check=True, env=env
    )
    reference = QCLPAttacker(method="conic").attack(open_grid(6, horizon=12), np.full(36, 0.3), 3.0).objective
    assert float(done.stdout) == pytest.approx(reference, rel=1e-7)


def test_pardiso_factorises_on_one_thread(pardiso):
    mkl = ctypes.CDLL(str(kkt._mkl_runtime()))
    assert mkl.MKL_Domain_Get_Max_Threads(4) == 1  # MKL_DOMAIN_PARDISO
    link = Path(os.environ["MKL_PARDISO_PATH"], "libmkl_rt.so")  # where Clarabel looks
    assert link.resolve() == kkt._mkl_runtime().resolve()


def test_pardiso_solves_the_whole_program_as_qdldl_does_and_repeats_bit_for_bit(pardiso):
    mdp = open_grid(6, horizon=12)
    _, mu = _expert_data(mdp)
    answers = [
        QCLPAttacker(method="conic", solver_options=TIGHT | {"direct_solve_method": method}).attack(mdp, mu, 3.0)
        for method in ("qdldl", "mkl", "mkl")
    ]
    reference, first, again = answers
    assert first.objective == pytest.approx(reference.objective, rel=1e-8)
    assert first.distance <= 3.0 * (1 + 1e-6) and _flow_residual(mdp, first.occupancy) <= 1e-9
    np.testing.assert_array_equal(again.occupancy, first.occupancy)


def test_the_support_method_through_pardiso_is_certified_at_the_same_optimum(pardiso, monkeypatch):
    mdp = open_grid(8, horizon=16)
    _, mu = _expert_data(mdp)
    poly = polytope(mdp)
    reference = solve_on_support(mdp, poly, mu, 5.0, "CLARABEL", {"direct_solve_method": "qdldl"})
    monkeypatch.setattr(kkt, "PARDISO_MIN_VARS", 0)  # every restricted program through Pardiso
    chosen = []

    def spy(*args):
        options = kkt.clarabel_options(*args)
        chosen.append(options["direct_solve_method"])
        return options

    monkeypatch.setattr(support, "clarabel_options", spy)
    found = solve_on_support(mdp, poly, mu, 5.0, "CLARABEL", {})
    assert chosen and set(chosen) == {"mkl"}
    assert reference is not None and found is not None
    assert found.lower_bound <= reference.objective + 1e-9 and reference.lower_bound <= found.objective + 1e-9
    assert found.objective == pytest.approx(reference.objective, rel=1e-6)
    assert np.linalg.norm(poly.F @ poly.from_full(found.occupancy) - mu) <= 5.0 * (1 + 1e-6)
    assert _flow_residual(mdp, found.occupancy) <= 1e-9
