"""Ending a task cleanly when it is cancelled: SLURM's ``scancel``, a launcher's cancel, Ctrl-C.

Within :func:`cancellable`, the first SIGTERM or SIGINT raises :class:`TaskCancelled` in the
task at once, wherever it is, except inside a :func:`critical_section` (runs being written),
which finishes first and raises it as it ends, even if its body failed. Later signals are
noted and ignored: a terminal's Ctrl-C reaches every worker, and a launcher's SIGTERM may
follow it, but a task winds down once. ``TaskCancelled`` derives from ``BaseException``, so
the ``except Exception`` that records a point's failure does not catch it: a cancelled point
is lost, not failed. The task then returns what it has (:func:`advirl.tasks.run_task`), and
its launcher looks the rest up in the store.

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

    def __reduce__(self) -> tuple[type[TaskCancelled], tuple[int]]:  # it may cross a process boundary
        return TaskCancelled, (self.signum,)


_installed = False  # whether cancellable() has its handlers in place
_protected = 0  # depth of critical sections
_received: int | None = None  # the first signal, once one came
_raised = False  # whether TaskCancelled has been raised for it


def last_signal() -> int | None:
    """The signal that cancelled the last :func:`cancellable` block of this process, if any."""
    return _received


def _raise() -> None:
    global _raised
    assert _received is not None
    _raised = True
    raise TaskCancelled(_received)


def _handler(signum: int, frame: object) -> None:
    global _received
    if _received is None:
        _received = signum
    if not _protected and not _raised:
        _raise()


@contextlib.contextmanager
def critical_section() -> Iterator[None]:
    """A block a cancel does not interrupt; a cancel received within raises as it ends."""
    global _protected
    _protected += 1
    try:
        yield
    finally:
        _protected -= 1
        if not _protected and _installed and _received is not None and not _raised:
            _raise()  # chained to the block's own error, if it raised one


@contextlib.contextmanager
def cancellable() -> Iterator[None]:
    """Within: :data:`SIGNALS` raise :class:`TaskCancelled` (in the main thread only)."""
    global _installed, _received, _raised
    if threading.current_thread() is not threading.main_thread() or _installed:
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    try:
        _installed, _received, _raised = True, None, False
        for s in SIGNALS:
            signal.signal(s, _handler)
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _installed = False
