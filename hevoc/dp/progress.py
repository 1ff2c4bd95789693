"""A one-line progress report on stderr for long horizons."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Report ``label: xx.x%  (t s)`` on stderr every 5 % of ``total``; silent when ``quiet`` or
    for fewer than 2000 steps."""

    def __init__(self, total: int, label: str, quiet: bool):
        self.total, self.label = total, label
        self.on = not quiet and total >= 2000
        self.next = 0.0
        self.t0 = time.perf_counter()

    def update(self, done: int) -> None:
        if not self.on:
            return
        frac = done / self.total
        if frac >= self.next or done == self.total:
            el = time.perf_counter() - self.t0
            sys.stderr.write(f"\r  {self.label}: {100 * frac:5.1f}%  ({el:.1f} s)")
            if done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
            self.next = frac + 0.05
