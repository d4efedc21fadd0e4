"""A sweep run in the background, its output read line by line as it comes (for a test that
acts while it runs), and the summary table a sweep prints at its end."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: What a sweep prints, within seconds, when its tracking store stops answering.
SAYS_DOWN = "does not answer; the sweep goes on"


class Sweep:
    """``python -m advirl --multirun`` in the background, its output read line by line as it comes."""

    def __init__(self, cwd: Path, *overrides: str, env: dict[str, str] | None = None):
        env = (env or dict(os.environ)) | {"PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "advirl", "--multirun", *overrides],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: queue.Queue[tuple[float, str]] = queue.Queue()
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put((time.monotonic(), line))

    def said(self, text: str, timeout: float) -> float:
        """When the sweep printed a line containing ``text`` (waiting up to ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                at, line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            self.output.append(line)
            if text in line:
                return at
        raise AssertionError(f"no line with {text!r} within {timeout:.0f} s:\n{''.join(self.output)[-3000:]}")

    def end(self, timeout: float) -> tuple[int, str]:
        code = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=10)  # its output's last lines
        while not self.lines.empty():
            self.output.append(self.lines.get()[1])
        return code, "".join(self.output)


def summary(stdout: str) -> dict[str, int]:
    """The counts of the summary table a sweep prints last: ``{outcome: points}``."""
    table = stdout[stdout.rindex("advirl sweep: ") :].splitlines()[1:]
    return {line.split()[0]: int(line.split()[1]) for line in table if line.split() and line.split()[1].isdigit()}
