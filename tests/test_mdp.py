import numpy as np
import pytest
import scipy.sparse as sp

from advirl.mdp import TabularMDP


def _valid():
    P = np.full((3, 2, 3), 1 / 3)
    return dict(
        transitions=P,
        initial=np.array([1.0, 0, 0]),
        horizon=4,
        features=np.eye(3),
        reward_weights=np.array([1.0, 0, -1]),
    )


def test_valid_mdp_builds_and_exposes_sparse_rows():
    mdp = TabularMDP(**_valid())
    assert mdp.n_states == 3 and mdp.n_actions == 2 and mdp.n_features == 3
    np.testing.assert_allclose(mdp.transitions.toarray().sum(axis=1), 1.0)
    np.testing.assert_allclose(mdp.reward, [1.0, 0, -1])


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("transitions", np.full((3, 2), 0.5), r"transitions: expected shape \(S, A, S\)"),
        ("transitions", np.full((3, 2, 4), 0.25), r"transitions: expected shape"),
        ("initial", np.array([0.5, 0.5]), r"initial: expected shape \(3,\)"),
        ("initial", np.array([0.5, 0.6, -0.1]), r"initial: negative .* s=2"),
        ("initial", np.array([0.5, 0.4, 0.0]), r"initial: sums to 0.9"),
        ("horizon", 0, r"horizon: must be an integer >= 1"),
        ("horizon", 2.5, r"horizon: must be an integer >= 1"),
        ("features", np.eye(2), r"features: expected shape \(3, d\)"),
        ("reward_weights", np.ones(2), r"reward_weights: expected shape \(3,\)"),
        ("discount", 0.0, r"discount: must lie in \(0, 1\]"),
    ],
)
def test_bad_fields_raise_naming_the_field(field, value, message):
    kwargs = _valid() | {field: value}
    with pytest.raises(ValueError, match=message):
        TabularMDP(**kwargs)


def _as_rows(P: np.ndarray) -> sp.csr_matrix:
    return sp.csr_matrix(P.reshape(-1, P.shape[2]))


@pytest.mark.parametrize("form", [np.asarray, _as_rows])
def test_negative_probability_names_its_index(form):
    kwargs = _valid()
    P = kwargs["transitions"].copy()
    P[1, 1] = [1.2, -0.2, 0.0]
    with pytest.raises(ValueError, match=r"negative probability at \(s, a, s'\)=\(1, 1, 1\)"):
        TabularMDP(**kwargs | {"transitions": form(P)})


@pytest.mark.parametrize("form", [np.asarray, _as_rows])
def test_non_finite_probability_names_its_index(form):
    kwargs = _valid()
    P = kwargs["transitions"].copy()
    P[2, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"non-finite entry at \(s, a, s'\)=\(2, 1, 2\)"):
        TabularMDP(**kwargs | {"transitions": form(P)})


def test_sparse_rows_must_stack_whole_states():
    with pytest.raises(ValueError, match=r"shape \(S·A, S\), row s·A \+ a; got \(5, 3\)"):
        TabularMDP(**_valid() | {"transitions": sp.csr_matrix(np.full((5, 3), 1 / 3))})


def test_dense_and_sparse_dynamics_give_one_mdp(small_mdp):
    P = small_mdp.dense_transitions()
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    # Duplicates (summed) and stored zeros (dropped) in the sparse form change nothing.
    rows = sp.coo_matrix(P.reshape(-1, P.shape[2]))
    half = rows.data / 2
    messy = sp.coo_matrix(
        (np.concatenate([half, half, [0.0]]), (np.r_[rows.row, rows.row, 0], np.r_[rows.col, rows.col, 0])),
        shape=rows.shape,
    )
    fields = dict(
        initial=small_mdp.initial,
        horizon=small_mdp.horizon,
        features=small_mdp.features,
        reward_weights=small_mdp.reward_weights,
        discount=small_mdp.discount,
    )
    for transitions in (P, messy):  # halving is exact, so the halves add up to P exactly
        other = TabularMDP(transitions, **fields)
        assert (other.transitions != small_mdp.transitions).nnz == 0
        assert other.fingerprint() == small_mdp.fingerprint()


def test_row_not_summing_to_one_names_its_index():
    kwargs = _valid()
    P = kwargs["transitions"].copy()
    P[2, 0, 0] += 1e-6
    with pytest.raises(ValueError, match=r"row \(s=2, a=0\) sums to"):
        TabularMDP(**kwargs | {"transitions": P})
    P[2, 0, 0] -= 1e-6 - 1e-10  # within tolerance
    TabularMDP(**kwargs | {"transitions": P})


def test_fields_are_read_only():
    mdp = TabularMDP(**_valid())
    with pytest.raises(ValueError):
        mdp.transitions.data[0] = 1.0


def test_an_mdps_pickle_and_cache_key_do_not_change_when_it_is_first_used():
    import pickle

    import joblib

    from advirl.envs import cliffworld

    mdp = cliffworld()
    key, copied = joblib.hash(mdp), pickle.loads(pickle.dumps(mdp))
    mask = mdp.reachable()  # fills the lazily computed reachability mask
    assert joblib.hash(mdp) == key == joblib.hash(cliffworld())  # the attack cache's key
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(mdp)).reachable(), mask)
    assert copied.fingerprint() == mdp.fingerprint()
