"""Clarabel's KKT solver: QDLDL for small programs, MKL's Pardiso for large ones where installed."""

import ctypes
import os
from pathlib import Path

import numpy as np
import pytest

from advirl.attackers import QCLPAttacker, kkt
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


def test_the_programs_size_chooses_the_kkt_solver_unless_the_options_do():
    large = kkt.PARDISO_MIN_VARS
    assert kkt.clarabel_options("CLARABEL", {"max_iter": 50}, large - 1) == {
        "direct_solve_method": "qdldl", "max_iter": 50,
    }  # fmt: skip
    expected = "mkl" if kkt.pardiso_available() else "qdldl"
    assert kkt.clarabel_options("CLARABEL", {}, large) == {"direct_solve_method": expected}
    assert kkt.clarabel_options("CLARABEL", {"direct_solve_method": "faer"}, large) == {"direct_solve_method": "faer"}
    assert kkt.clarabel_options("SCS", {"eps": 1e-6}, large) == {"eps": 1e-6}


def test_without_mkl_every_program_uses_qdldl(monkeypatch, tmp_path, fresh_lookup):
    monkeypatch.setattr(kkt.sys, "prefix", str(tmp_path))  # an environment whose lib/ has no libmkl_rt
    assert not kkt.pardiso_available()
    assert kkt.direct_solve_method(10**9) == "qdldl"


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
    found = solve_on_support(mdp, poly, mu, 5.0, "CLARABEL", {})
    assert reference is not None and found is not None
    assert found.lower_bound <= reference.objective + 1e-9 and reference.lower_bound <= found.objective + 1e-9
    assert found.objective == pytest.approx(reference.objective, rel=1e-6)
    assert np.linalg.norm(poly.F @ poly.from_full(found.occupancy) - mu) <= 5.0 * (1 + 1e-6)
    assert _flow_residual(mdp, found.occupancy) <= 1e-9
