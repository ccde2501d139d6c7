"""A fake monotonic clock for the safety tests (style of lerobot tests/fixtures/cadence.py FakeClock)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest


@dataclass
class FakeClock:
    """Monotonic nanoseconds that move only when the test says so; ``tick()`` is one control period."""

    now_ns: int = 1_000_000_000
    period_ns: int = 1_000_000  # 1 kHz control tick (SPEC §8)

    def tick(self, n: int = 1) -> int:
        self.now_ns += n * self.period_ns
        return self.now_ns

    def advance_ms(self, ms: float) -> int:
        self.now_ns += round(ms * 1_000_000)
        return self.now_ns


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()
