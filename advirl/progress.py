"""What a person sees while a sweep runs: one progress display, then a short summary.

On a terminal, a tqdm bar that updates in place (points done, failed and skipped, the
rate and an ETA). Elsewhere (CI, log files), one line every 5% of the points.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from typing import IO

from advirl.sweep import OUTCOMES

#: Without a terminal, print a line each time another 1/LINES of the points is done (every 5%).
LINES = 20
#: The summary quotes this many distinct messages of failed points (all are in their runs).
QUOTED = 3


class SweepProgress:
    """Counts outcomes (``finished``, ``failed``, ``skipped``, ``lost``) of ``total`` points as
    they end; ``workers``: how many tasks may run at once (a cluster may run fewer)."""

    def __init__(self, total: int, workers: int, stream: IO[str] | None = None, tty: bool | None = None):
        self.total, self.workers = total, workers
        self.stream = stream or sys.stdout
        self.counts: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()  # the first distinct messages of failed points
        self.start = time.perf_counter()
        self._lines = 0  # lines printed so far, without a terminal
        is_tty = self.stream.isatty() if tty is None else tty
        self._bar = None
        if is_tty:
            from tqdm import tqdm

            self._bar = tqdm(total=total, file=self.stream, unit="pt", dynamic_ncols=True, desc="advirl sweep")

    @property
    def done(self) -> int:
        return sum(self.counts.values())

    def _shown(self) -> tuple[str, ...]:
        """The outcomes to show: ``lost`` only once a task has died."""
        return OUTCOMES if self.counts["lost"] else OUTCOMES[:-1]

    def _status(self) -> str:
        return ", ".join(f"{self.counts[k]} {k}" for k in self._shown())

    def update(self, outcome: str, error: str | None = None) -> None:
        self.counts[outcome] += 1
        if outcome == "failed" and error and (error in self.errors or len(self.errors) < QUOTED):
            self.errors[error] += 1
        if self._bar is not None:
            self._bar.set_postfix_str(self._status(), refresh=False)
            self._bar.update(1)
        elif self.done * LINES >= (self._lines + 1) * self.total:
            elapsed = time.perf_counter() - self.start
            rate = self.done / elapsed if elapsed > 0 else float("inf")
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            print(
                f"advirl sweep: {self.done}/{self.total} points ({self.done / self.total:.0%}): {self._status()}; "
                f"{rate:.1f} points/s, ETA {eta:.0f} s",
                file=self.stream,
                flush=True,
            )
            self._lines = self.done * LINES // self.total

    def close(self) -> str:
        """Stop the display and print (and return) the summary table."""
        if self._bar is not None:
            self._bar.close()
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed if elapsed > 0 else float("nan")
        lines = [
            f"advirl sweep: {self.done} points in {elapsed:.1f} s ({rate:.1f} points/s, "
            f"{self.workers} task{'s' if self.workers != 1 else ''} at once at most)",
            *(f"  {k:<9} {self.counts[k]:>7}" for k in self._shown()),
        ]
        if self.counts["failed"]:
            lines += [f"  failed ({n} point{'s' if n > 1 else ''}): {error}" for error, n in self.errors.items()]
            more = " (and the others')" if self.counts["failed"] > self.errors.total() else ""
            lines.append(f"  these messages{more} are in the failed points' runs, as their `error` tag")
        if self.counts["lost"]:
            lines.append(
                "  lost points were not written (their task died, was cancelled, or the store did not answer; "
                "see the log): run the same command again to run them"
            )
        table = "\n".join(lines)
        print(table, file=self.stream, flush=True)
        return table
