"""A progress line for long batched work: done/total, rate, ETA (stderr)."""

import sys
import time

from absynth import interrupts


class Progress:
    """Prints ``label  done/total unit  rate/s  ETA`` as work completes.

    On a terminal the line is redrawn in place; elsewhere (logs, CI) one line is
    printed per update, at most every ``every`` seconds, and at the end.
    """

    def __init__(self, total: int, unit: str, label: str = "", stream=None, every=5.0):
        self.total, self.unit, self.label = total, unit, label
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.every = every
        self.start = time.perf_counter()
        self.last_print = -1e9
        self.done = 0
        self.counted = 0  # work done in this process (resumed work excluded from the rate)

    def update(self, n: int, counted: bool = True):
        interrupts.check()  # a Ctrl-C a callback swallowed stops the work here
        self.done += n
        if counted:
            self.counted += n
        now = time.perf_counter()
        if self.tty or now - self.last_print >= self.every or self.done >= self.total:
            self._print(now)
            self.last_print = now

    def _print(self, now):
        elapsed = now - self.start
        rate = self.counted / elapsed if elapsed > 0 and self.counted else 0.0
        left = self.total - self.done
        eta = f"ETA {left / rate:.0f} s" if rate > 0 and left > 0 else ""
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (width - filled)
        line = (
            f"{self.label} [{bar}] {self.done}/{self.total} {self.unit}  "
            f"{rate:.4g} {self.unit}/s  {eta}"
        ).rstrip()
        if self.tty:
            end = "\n" if self.done >= self.total else ""
            self.stream.write("\r" + line + "\033[K" + end)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
