"""A stopwatch over caller-supplied monotonic nanoseconds, shared by the peg and wire scoring machines.

Why: the scoring machines must be replayable from a recording and testable exactly, so they never read a
clock; every time they see is the ``now_ns`` (``time.monotonic_ns()``) stamped by the control loop. This
module holds the one conversion from nanoseconds to the seconds that results are reported in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

logger = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000


def ns_to_s(ns: int) -> float:
    """Nanoseconds (an interval) to float seconds."""
    return ns / NS_PER_S


def s_to_ns(s: float) -> int:
    """Float seconds to integer nanoseconds (rounded, so 0.1 s is exactly 100 000 000 ns)."""
    return round(s * NS_PER_S)


@dataclass(slots=True)
class Stopwatch:
    """Start/stop instants in monotonic ns; ``elapsed_s(now_ns)`` is live while running, fixed after stop."""

    start_ns: int | None = None
    stop_ns: int | None = None

    @property
    def started(self) -> bool:
        return self.start_ns is not None

    @property
    def stopped(self) -> bool:
        return self.stop_ns is not None

    def start(self, now_ns: int) -> None:
        if self.start_ns is None:
            self.start_ns = now_ns

    def stop(self, now_ns: int) -> None:
        if self.start_ns is not None and self.stop_ns is None:
            self.stop_ns = now_ns

    def elapsed_ns(self, now_ns: int) -> int:
        """0 before the start; ``now - start`` while running; ``stop - start`` after the stop."""
        if self.start_ns is None:
            return 0
        end = self.stop_ns if self.stop_ns is not None else now_ns
        return max(0, end - self.start_ns)

    def elapsed_s(self, now_ns: int) -> float:
        return ns_to_s(self.elapsed_ns(now_ns))
