import numpy as np
import pytest

from advirl.mdp import TabularMDP
from tests.shared import SHARED

#: The `cluster` tests' tracking server and sweeps (each module that uses the server starts its own).
pytest_plugins = ["tests.cluster.fixtures"]


@pytest.fixture(autouse=True, scope="session")
def _user_cache(tmp_path_factory):
    """The tests' own user cache (the empty MLflow store of ``tracking.empty_store``), not
    the home folder's; subprocesses inherit it."""
    mp = pytest.MonkeyPatch()
    mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("user-cache")))
    yield
    mp.undo()


def random_mdp(
    seed: int,
    n_states: int = 6,
    n_actions: int = 3,
    horizon: int = 5,
    n_features: int | None = None,
    discount: float = 1.0,
) -> TabularMDP:
    """A small dense random MDP; one-hot features unless ``n_features`` is given."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(n_states, 0.5), size=(n_states, n_actions))
    p0 = rng.dirichlet(np.ones(n_states))
    phi = np.eye(n_states) if n_features is None else rng.normal(size=(n_states, n_features))
    w = rng.normal(size=phi.shape[1])
    return TabularMDP(P, p0, horizon, phi, w, discount=discount, name=f"random{seed}")


@pytest.fixture(params=[0, 1, 2])
def small_mdp(request) -> TabularMDP:
    return random_mdp(request.param, discount=[1.0, 0.9, 0.95][request.param])


def pytest_collection_modifyitems(items):
    """Under pytest-xdist (``make test`` runs four workers, ``--dist loadgroup``): the tests of a
    module that use a :func:`tests.shared.shared` fixture (a server, a cluster, a built wheel)
    run on one worker, so that it is made once (xdist sends the largest groups out first).
    Every other test goes wherever a worker is free."""
    for item in items:
        if SHARED & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
