"""A dependency-free progress line for long work (training, inference, benchmarks)."""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager


class Progress:
    """``with Progress(total, "train") as p: p.update(1, loss=0.1)`` prints one refreshing line to stderr
    (plain lines, at most one per ``min_interval`` seconds, when stderr is not a terminal)."""

    def __init__(self, total: int, desc: str = "", enabled: bool = True, min_interval: float = 0.5, start: int = 0):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.n, self.start_n = start, start
        self.t0 = self.last = time.time()
        self.tty = sys.stderr.isatty()
        self.min_interval = min_interval if self.tty else max(min_interval, 10.0)

    def update(self, k: int = 1, **info) -> None:
        self.n += k
        now = time.time()
        if self.enabled and (now - self.last >= self.min_interval or self.n >= self.total):
            self.last = now
            self._print(now, info)

    def _print(self, now: float, info: dict) -> None:
        done = self.n - self.start_n
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        extra = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items())
        pct = 100.0 * self.n / max(self.total, 1)
        line = f"{self.desc} {self.n}/{self.total} ({pct:.0f}%) {rate:.2f} it/s eta {eta:.0f}s {extra}"
        sys.stderr.write(("\r" + line + "\033[K") if self.tty else line + "\n")
        sys.stderr.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")


# the bar that ``tick`` advances: the loops of long work (optimiser and sampler steps) tick it without
# being handed it, so their signatures stay those of pure functions; none active, a tick costs nothing
_ACTIVE: list[Progress] = []


@contextmanager
def reporting(bar: Progress):
    """Within this block ``tick`` advances ``bar``."""
    _ACTIVE.append(bar)
    try:
        yield bar
    finally:
        _ACTIVE.remove(bar)


def tick(k: int = 1) -> None:
    """One step of the work ``reporting`` shows (no-op outside it)."""
    if _ACTIVE:
        _ACTIVE[-1].update(k)
