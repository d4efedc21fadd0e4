"""Ending a task cleanly when it is cancelled: SLURM's ``scancel``, a launcher's cancel, Ctrl-C.

Within :func:`cancellable`, SIGTERM and SIGINT raise :class:`TaskCancelled` in the task
at once, wherever it is, except inside a :func:`critical_section` (a run being written),
which finishes first and raises it as it ends. ``TaskCancelled`` derives from
``BaseException``, so the ``except Exception`` that records a point's failure does not
catch it: a cancelled point is lost, not failed. The task then returns what it has
(:func:`advirl.tasks.run_task`), and its launcher looks the rest up in the store.

Signal handlers belong to the main thread; elsewhere :func:`cancellable` does nothing.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

#: The signals that cancel a task.
SIGNALS = (signal.SIGTERM, signal.SIGINT)


class TaskCancelled(BaseException):
    """The task was sent ``signum``."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"cancelled ({signal.Signals(signum).name})")


_installed = False  # whether cancellable() has its handlers in place
_protected = 0  # depth of critical sections
_received: int | None = None  # a signal not yet acted on
_last: int | None = None  # the signal that cancelled the last task run here, if one did


def last_signal() -> int | None:
    """The signal that cancelled the last :func:`cancellable` block of this process, if any."""
    return _last


def _handler(signum: int, frame: object) -> None:
    global _received, _last
    _received = _last = signum
    if not _protected:
        raise TaskCancelled(signum)


@contextlib.contextmanager
def critical_section() -> Iterator[None]:
    """A block a cancel does not interrupt; a cancel received within raises as it ends."""
    global _protected, _received
    _protected += 1
    try:
        yield
    finally:
        _protected -= 1
    if not _protected and _received is not None and _installed:
        signum, _received = _received, None
        raise TaskCancelled(signum)


@contextlib.contextmanager
def cancellable() -> Iterator[None]:
    """Within: :data:`SIGNALS` raise :class:`TaskCancelled` (in the main thread only)."""
    global _installed, _received, _last
    if threading.current_thread() is not threading.main_thread() or _installed:
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    _installed, _received, _last = True, None, None
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _installed, _received = False, None
