"""A small bounded in-process cache: what a worker keeps between the points it computes."""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import TypeVar

T = TypeVar("T")


class BoundedCache:
    """``get(key, build)`` returns the value for ``key``, built on a miss; the oldest entry
    goes once ``size`` are held. Per process: loky workers and cluster tasks each keep their own."""

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"size: must be >= 1, got {size}")
        self.size = size
        self._store: dict[Hashable, object] = {}

    def reserve(self, size: int) -> None:
        """Hold at least ``size`` entries from now on."""
        self.size = max(self.size, size)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._store

    def get(self, key: Hashable, build: Callable[[], T]) -> T:
        if key not in self._store:
            if len(self._store) >= self.size:
                self._store.pop(next(iter(self._store)))
            self._store[key] = build()
        return self._store[key]  # type: ignore[return-value]
