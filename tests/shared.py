"""Fixtures too costly to set up more than once: a server, a cluster, a built wheel, a store
of sweeps. :func:`shared` makes one module-scoped and names it, and ``tests/conftest.py``
keeps the tests that use one on a single pytest-xdist worker, so that it is set up once.
A cheap module-scoped fixture (a world, a composed config) stays a plain ``pytest.fixture``:
its tests spread over the workers, each worker making its own."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import pytest

F = TypeVar("F", bound=Callable)

#: The names of the fixtures made with :func:`shared`.
SHARED: set[str] = set()


def shared(fixture: F) -> F:
    """``fixture`` as a module-scoped fixture whose tests run on one worker."""
    SHARED.add(fixture.__name__)
    return pytest.fixture(scope="module")(fixture)
