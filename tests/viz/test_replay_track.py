"""ReplayTrack's pure logic: which tick is shown at a time, and the task state read from the trial's events."""

from __future__ import annotations

import numpy as np
import pytest

from app.replay import ReplayTrack
from hardware.pedal.geometry import DEFAULT_GEOMETRY
from hardware.pedal.reading import pedal_state_from_tared

MS = 1_000_000


def _track(**kw) -> ReplayTrack:
    n = 1001  # one second at the 1 kHz tick (SPEC §8)
    t = 5_000 * MS + np.arange(n, dtype=np.int64) * MS
    base = dict(trial_id=1, task="peg", interface="buttons", tool="pin", arrangement=0, wire_path=None, t_ns=t,
                joints=np.tile(np.linspace(0, 1, n)[:, None], (1, 6)), tool_pose=np.zeros((n, 4)), tared_n=None,
                collisions=(), wrong_hits_ns=(), presses=(), led_start=(False,) * 5, stops=())
    base.update(kw)
    return ReplayTrack(**base)


def test_the_tick_shown_is_the_last_at_or_before_the_time() -> None:
    tr = _track()
    assert tr.duration_s == pytest.approx(1.0)
    assert tr.index_at(0.0) == 0 and tr.index_at(0.0004) == 0 and tr.index_at(0.001) == 1
    assert tr.index_at(0.5) == 500 and tr.index_at(1.0) == 1000 and tr.index_at(7.0) == 1000
    assert tr.index_at(-1.0) == 0


def test_leds_ring_counts_and_stop_come_from_the_events() -> None:
    t0 = 5_000 * MS
    tr = _track(presses=((t0 + 200 * MS, 2), (t0 + 600 * MS, 0)), collisions=((t0 + 300 * MS, t0 + 400 * MS),),
                wrong_hits_ns=(t0 + 700 * MS,), stops=((t0 + 800 * MS, True), (t0 + 900 * MS, False)))
    s = tr.snapshot(100)
    assert s.leds == (False,) * 5 and not s.ring_touching and s.collisions == 0 and not s.stopped
    assert tr.snapshot(200).leds == (False, False, True, False, False)  # lit at its first press
    s = tr.snapshot(350)
    assert s.ring_touching and s.collisions == 1
    s = tr.snapshot(400)
    assert not s.ring_touching and s.collisions == 1  # the contact ended at end_ns
    assert tr.snapshot(650).leds == (True, False, True, False, False)
    assert tr.snapshot(750).wrong_hits == 1
    assert tr.snapshot(850).stopped and not tr.snapshot(950).stopped
    assert tr.snapshot(500).clock_s == pytest.approx(0.5)
    assert tr.snapshot(500).joints_rad == pytest.approx((0.5,) * 6)


def test_a_pedal_tick_shows_the_pose_and_forces_of_its_tared_newtons() -> None:
    tared = np.zeros((1001, 8))
    tared[:, 0] = 3.0  # cell 1 pushed 3 N above its preload
    tr = _track(interface="pedal", tared_n=tared)
    s = tr.snapshot(10)
    st = pedal_state_from_tared(tared[10], DEFAULT_GEOMETRY)
    assert s.forces8_n == pytest.approx(tuple(DEFAULT_GEOMETRY.rest_forces_n + tared[10]))
    assert s.pedal_pose == pytest.approx((st.pose[0], st.pose[1], st.pose[2], st.pitch))
    assert s.pedal_pose[:2] != pytest.approx((0.0, 0.0)), "an unbalanced cell moves the plate"
