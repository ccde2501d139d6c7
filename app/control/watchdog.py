"""The control loop watching itself: a late tick stops the arm, and its figures cover the last second and minute.

Why: a loop that falls behind (a busy machine, a GIL held elsewhere) keeps sending the last command while
the subject's foot has moved on, and averages since start-up hide it (they showed 961 ticks/s while the
loop made 620). dVRK's habit is a watchdog on the loop's own timing; here:

- `Watchdog`: a tick that starts more than `late_after_ms` after its deadline, or `late_run` ticks in a
  row that each start more than a period after theirs, trips it once; the loop then holds the arm through the
  safety gate (it moves again only from neutral input) and records a `watchdog` event. It re-arms on the
  first tick on time.
- `TickFigures`: per-tick counters in one-second buckets (ticks, missed deadlines, tick time,
  frame -> arm latency and the tick's lateness (start after its deadline) as log-spaced histograms, frames received, ticks recorded). Percentiles of the
  last minute come from summing 60 buckets' histograms, so nothing on the tick sorts anything, and a
  closed bucket is a small picklable value the control process can hand to the web process.

Histogram bins are 2**(1/16) wide (4.4 %): a p99 is exact to that resolution. Pure logic, no clock of its
own: the loop passes its tick times.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BINS_PER_OCTAVE = 16
N_BINS = 24 * BINS_PER_OCTAVE + 1  # 1 us .. 16 s; bin 0 holds everything under 1 us
SECOND_NS = 1_000_000_000
MINUTE_BUCKETS = 60


def bin_of(us: float) -> int:
    """The histogram bin of a duration in microseconds (0 for anything under 1 us)."""
    if us < 1.0:
        return 0
    return min(N_BINS - 1, 1 + int(math.log2(us) * BINS_PER_OCTAVE))


def bin_value(index: int) -> float:
    """The value a bin stands for: the geometric middle of its edges (us)."""
    if index == 0:
        return 0.5
    return 2.0 ** ((index - 0.5) / BINS_PER_OCTAVE)


@dataclass(frozen=True, slots=True)
class WatchdogConfig:
    """When the loop counts as too late to keep driving the arm."""

    late_after_ms: float = 10.0
    """One tick starting this late stops the arm (10 ticks' worth of foot motion at 1 kHz)."""
    late_run: int = 50
    """This many consecutive ticks starting over a period late stop it too (50 ms behind at 1 kHz)."""

    def __post_init__(self) -> None:
        if not self.late_after_ms > 0:
            raise ValueError(f"late_after_ms must be > 0, got {self.late_after_ms}")
        if self.late_run < 1:
            raise ValueError(f"late_run must be >= 1, got {self.late_run}")


class Watchdog:
    """`observe(lateness_ns, period_ns)` per tick; returns why it trips (once per late episode), else None."""

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self._bound_ns = round(self.config.late_after_ms * 1e6)
        self._run = 0
        self._tripped = False
        self.trips = 0

    def observe(self, lateness_ns: int, period_ns: int) -> str | None:
        """`lateness_ns`: how long after its deadline this tick started. Within one period counts as on
        time (a sleep always wakes a little after its deadline; a tick a whole period late is behind)."""
        if lateness_ns <= period_ns:
            self._run = 0
            self._tripped = False  # re-armed: the next late episode trips again
            return None
        self._run += 1
        reason = None
        if lateness_ns > self._bound_ns:
            reason = f"tick {lateness_ns / 1e6:.1f} ms late (bound {self.config.late_after_ms:g} ms)"
        elif self._run >= self.config.late_run:
            reason = f"{self._run} ticks in a row late (bound {self.config.late_run})"
        if reason is None or self._tripped:
            return None
        self._tripped = True
        self.trips += 1
        return reason


@dataclass(slots=True)
class Bucket:
    """One second of the loop: counts and histograms (picklable, so the control process can send it)."""

    start_ns: int
    end_ns: int = 0
    ticks: int = 0
    missed: int = 0
    frames: int = 0
    recorded: int = 0
    late_stops: int = 0
    tick_hist: list[int] = field(default_factory=lambda: [0] * N_BINS)
    lat_hist: list[int] = field(default_factory=lambda: [0] * N_BINS)
    # how long after its deadline each tick started: what the watchdog's bound is chosen from
    late_hist: list[int] = field(default_factory=lambda: [0] * N_BINS)


class TickFigures:
    """The loop's side: count each tick into the open bucket; `tick()` returns a bucket when it closes."""

    def __init__(self, now_ns: int) -> None:
        self._open = Bucket(now_ns)

    def tick(self, now_ns: int, *, tick_us: float, missed: bool, latency_us: float | None, frames: int,
             recorded: bool, late_us: float | None = None) -> Bucket | None:
        b = self._open
        b.ticks += 1
        b.missed += missed
        b.frames += frames
        b.recorded += recorded
        b.tick_hist[bin_of(tick_us)] += 1
        if latency_us is not None:
            b.lat_hist[bin_of(latency_us)] += 1
        if late_us is not None:
            b.late_hist[bin_of(late_us)] += 1
        if now_ns - b.start_ns < SECOND_NS:
            return None
        b.end_ns = now_ns
        self._open = Bucket(now_ns)
        return b

    def late_stop(self) -> None:
        self._open.late_stops += 1


def _percentile(hist: np.ndarray, q: float) -> float | None:
    total = int(hist.sum())
    if total == 0:
        return None
    rank = math.ceil(q / 100.0 * total)
    return bin_value(int(np.searchsorted(np.cumsum(hist), max(rank, 1))))


def _max(hist: np.ndarray) -> float | None:
    nonzero = np.flatnonzero(hist)
    return bin_value(int(nonzero[-1])) if len(nonzero) else None


def summarise(buckets: list[Bucket]) -> dict[str, Any]:
    """The figures of consecutive closed buckets (an empty window gives zeros and None percentiles)."""
    span_s = sum(b.end_ns - b.start_ns for b in buckets) / 1e9
    ticks = sum(b.ticks for b in buckets)
    missed = sum(b.missed for b in buckets)
    tick_h = np.sum([b.tick_hist for b in buckets], axis=0) if buckets else np.zeros(N_BINS)
    lat_h = np.sum([b.lat_hist for b in buckets], axis=0) if buckets else np.zeros(N_BINS)
    lat50, lat99 = _percentile(lat_h, 50), _percentile(lat_h, 99)
    late_h = np.sum([b.late_hist for b in buckets], axis=0) if buckets else np.zeros(N_BINS)
    late = {f"late_ms_{name}": None if v is None else v / 1e3
            for name, v in (("p50", _percentile(late_h, 50)), ("p99", _percentile(late_h, 99)),
                            ("p999", _percentile(late_h, 99.9)), ("max", _max(late_h)))}
    return {
        "span_s": span_s, "ticks": ticks, "ticks_per_s": ticks / span_s if span_s else 0.0,
        "missed_deadlines": missed, "missed_fraction": missed / ticks if ticks else 0.0,
        "tick_us_p50": _percentile(tick_h, 50), "tick_us_p99": _percentile(tick_h, 99),
        "latency_ms_p50": None if lat50 is None else lat50 / 1e3,
        "latency_ms_p99": None if lat99 is None else lat99 / 1e3,
        "frames_received": sum(b.frames for b in buckets), "ticks_recorded": sum(b.recorded for b in buckets),
        "late_stops": sum(b.late_stops for b in buckets), **late,
    }


class FigureWindow:
    """The reader's side: the last minute of closed buckets, the last second, and totals since a reset."""

    def __init__(self) -> None:
        self._minute: deque[Bucket] = deque(maxlen=MINUTE_BUCKETS)
        self._total: Bucket | None = None

    def add(self, bucket: Bucket) -> None:
        self._minute.append(bucket)
        t = self._total
        if t is None:
            self._total = Bucket(bucket.start_ns, bucket.end_ns, bucket.ticks, bucket.missed, bucket.frames,
                                 bucket.recorded, bucket.late_stops, list(bucket.tick_hist), list(bucket.lat_hist),
                                 list(bucket.late_hist))
            return
        t.end_ns = bucket.end_ns
        t.ticks += bucket.ticks
        t.missed += bucket.missed
        t.frames += bucket.frames
        t.recorded += bucket.recorded
        t.late_stops += bucket.late_stops
        t.tick_hist = [a + b for a, b in zip(t.tick_hist, bucket.tick_hist, strict=True)]
        t.lat_hist = [a + b for a, b in zip(t.lat_hist, bucket.lat_hist, strict=True)]
        t.late_hist = [a + b for a, b in zip(t.late_hist, bucket.late_hist, strict=True)]

    def reset(self) -> None:
        self._minute.clear()
        self._total = None

    def totals(self) -> dict[str, Any]:
        """Figures of every closed second since the start or the last reset."""
        return summarise([self._total] if self._total is not None else [])

    def figures(self) -> dict[str, Any]:
        buckets = list(self._minute)  # a copy: the loop's thread may append meanwhile
        return {"last_s": summarise(buckets[-1:]), "last_10s": summarise(buckets[-10:]),
                "last_min": summarise(buckets)}
