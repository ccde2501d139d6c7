"""The loop's watchdog and windowed figures as pure logic (the loop passes its tick times).

Numbers: 1 kHz tick (SPEC §8: period 1 ms), the watchdog's bound 10 ms and run of 50 (issue #12).
"""

from __future__ import annotations

import pytest

from app.control.watchdog import (
    SECOND_NS,
    FigureWindow,
    TickFigures,
    Watchdog,
    WatchdogConfig,
    bin_of,
    bin_value,
    summarise,
)

PERIOD = 1_000_000  # 1 kHz


def test_one_tick_past_the_bound_trips_once_and_rearms_on_time() -> None:
    dog = Watchdog(WatchdogConfig(late_after_ms=10.0, late_run=50))
    assert dog.observe(200_000, PERIOD) is None  # a sleep's usual overshoot
    assert dog.observe(9_900_000, PERIOD) is None  # late, but inside the bound
    reason = dog.observe(10_500_000, PERIOD)
    assert reason is not None and "10.5 ms late" in reason
    assert dog.observe(30_000_000, PERIOD) is None  # the same late episode: one stop
    assert dog.observe(0, PERIOD) is None  # on time again: re-armed
    assert dog.observe(12_000_000, PERIOD) is not None
    assert dog.trips == 2


def test_a_run_of_late_ticks_trips_at_its_length() -> None:
    dog = Watchdog(WatchdogConfig(late_after_ms=10.0, late_run=50))
    out = [dog.observe(2 * PERIOD, PERIOD) for _ in range(50)]
    assert out[:49] == [None] * 49
    assert out[49] is not None and "50 ticks in a row" in out[49]
    dog.observe(0, PERIOD)
    # a run broken by one tick on time starts counting again
    assert [dog.observe(2 * PERIOD, PERIOD) for _ in range(49)] == [None] * 49
    assert dog.observe(PERIOD // 2, PERIOD) is None
    assert [dog.observe(2 * PERIOD, PERIOD) for _ in range(49)] == [None] * 49


def test_bad_watchdog_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="late_after_ms"):
        WatchdogConfig(late_after_ms=0)
    with pytest.raises(ValueError, match="late_run"):
        WatchdogConfig(late_run=0)


def test_bins_keep_a_value_within_their_width() -> None:
    for us in (1.0, 3.7, 250.0, 999.0, 1_234.5, 2e6):
        assert abs(bin_value(bin_of(us)) / us - 1) < 2 ** (1 / 16) - 1


def _run(fig: TickFigures, win: FigureWindow, t: int, *, seconds: int, rate: int, missed_every: int = 0,
         tick_us: float = 100.0, lat_us: float = 500.0) -> int:
    """Tick at `rate` for `seconds` from `t` (a continuous clock); returns the time after."""
    step = SECOND_NS // rate
    for i in range(seconds * rate):
        t += step
        b = fig.tick(t, tick_us=tick_us, missed=bool(missed_every) and i % missed_every == 0,
                     latency_us=lat_us, frames=1, recorded=i % 2 == 0)
        if b is not None:
            win.add(b)
    return t


def test_the_last_second_is_not_an_average_since_start() -> None:
    fig, win = TickFigures(0), FigureWindow()
    t = _run(fig, win, 0, seconds=59, rate=1000, tick_us=100.0)  # a minute at 1 kHz, on time
    _run(fig, win, t, seconds=2, rate=600, missed_every=2, tick_us=1500.0, lat_us=4000.0)  # then bad seconds
    f = win.figures()
    last, minute = f["last_s"], f["last_min"]
    assert 595 <= last["ticks_per_s"] <= 605
    assert 0.45 <= last["missed_fraction"] <= 0.55
    assert abs(last["tick_us_p50"] / 1500 - 1) < 0.05 and abs(last["latency_ms_p99"] / 4.0 - 1) < 0.05
    assert 950 <= minute["ticks_per_s"] <= 1000  # the minute dilutes the bad second, the second does not
    assert minute["missed_fraction"] < 0.03
    assert abs(minute["tick_us_p50"] / 100 - 1) < 0.05
    assert abs(minute["frames_received"] - minute["ticks"]) <= 1
    assert 0.49 < minute["ticks_recorded"] / minute["ticks"] < 0.51
    total = win.totals()  # since the start: 59 good seconds and the bad ones so far
    assert total["ticks"] > minute["ticks"] - 1 and total["span_s"] >= 59


def test_an_empty_window_says_so() -> None:
    f = FigureWindow().figures()
    assert f["last_s"]["ticks"] == 0 and f["last_s"]["tick_us_p99"] is None
    assert f["last_min"]["ticks_per_s"] == 0.0


def test_the_figures_give_how_late_the_ticks_started() -> None:
    # 1001 ticks of one second: 981 start 0.1 ms after their deadline, 19 at 3 ms, one at 12 ms
    figures = TickFigures(0)
    lates = [100.0] * 980 + [3000.0] * 19 + [12000.0]
    closed = None
    for i, late in enumerate(lates):
        closed = figures.tick(i * 1_000_000, tick_us=50.0, missed=False, latency_us=None, frames=1,
                              recorded=False, late_us=late) or closed
    closed = figures.tick(SECOND_NS, tick_us=50.0, missed=False, latency_us=None, frames=1, recorded=False,
                          late_us=100.0) or closed
    assert closed is not None
    got = summarise([closed])
    width = 2 ** (1 / 16)  # one histogram bin
    assert 0.1 / width <= got["late_ms_p50"] <= 0.1 * width
    assert 3.0 / width <= got["late_ms_p99"] <= 3.0 * width  # the 991st tick of 1001 is a 3 ms one
    assert 12.0 / width <= got["late_ms_max"] <= 12.0 * width
