"""Which process a PID is: its start time and command line, read from Linux's ``/proc``.

A PID read back from a file, or from a sweep's parent run, may since have been reused by
another process: a process is identified by its PID *and* its start time (clock ticks
since boot, ``/proc/<pid>/stat`` field 22), which no two processes on one boot share.
Elsewhere than Linux each reading is ``None``, and :func:`is_running` falls back to
asking whether the PID exists.
"""

from __future__ import annotations

import os
from pathlib import Path


def start_ticks(pid: int | str = "self") -> int | None:
    """When process ``pid`` started, in clock ticks since boot; ``None`` if it is not there."""
    try:
        # The command name, in parentheses, may hold spaces: the fields follow its last ")".
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def command_line(pid: int | str = "self") -> list[str] | None:
    """Process ``pid``'s arguments, ``None`` if it is not there."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return raw.decode(errors="replace").split("\0")[:-1]


def is_running(pid: int, started: int | None) -> bool:
    """Whether ``pid`` is still the process that started at ``started`` ticks."""
    if started is not None and Path("/proc").is_dir():
        return start_ticks(pid) == started
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: it exists
        return True
    return True


def age_seconds() -> float | None:
    """Seconds since this process started (10 ms resolution), else ``None``."""
    ticks = start_ticks()
    try:
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return None if ticks is None else uptime - ticks / os.sysconf("SC_CLK_TCK")
