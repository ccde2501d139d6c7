"""Wire scoring follows A3.4.2 with hand-built event sequences (no pybullet, no clock)."""

from __future__ import annotations

import pytest

from app.sim.events import PinHitWrong, RingOnPlate, RingTouchesWire
from app.tasks import WireScoring, WireScoringConfig

MS = 1_000_000
S = 1_000_000_000
T0 = 17 * S


def armed_on(plate: str, config: WireScoringConfig | None = None) -> WireScoring:
    m = WireScoring(config)
    m.start(T0)
    m.feed(RingOnPlate(plate, True), T0 + 10 * MS)  # the sim reports the ring resting on its start plate
    return m


@pytest.mark.parametrize(("start", "finish"), [("a", "b"), ("b", "a")])
def test_either_end_can_start_and_the_clock_runs_leave_to_touch(start: str, finish: str) -> None:
    m = armed_on(start)
    assert m.phase == "armed" and m.clock_s(T0 + 3 * S) == 0.0  # waiting on the plate is not timed
    m.feed(RingOnPlate(start, False), T0 + 3 * S)
    assert m.phase == "running"
    assert m.clock_s(T0 + 4 * S) == pytest.approx(1.0)
    m.feed(RingOnPlate(finish, True), T0 + 45 * S + 250 * MS)
    r = m.result()
    assert r.success and m.phase == "completed"
    assert r.start_plate == start and r.finish_plate == finish
    assert r.completion_time_s == pytest.approx(42.25)
    assert r.started_at_s == pytest.approx(3.0)
    assert r.collisions == 0 and r.collision_time_s == 0.0


def test_touching_the_start_plate_again_does_not_finish() -> None:
    m = armed_on("a")
    m.feed(RingOnPlate("a", False), T0 + S)
    m.feed(RingOnPlate("a", True), T0 + 2 * S)  # back on the start plate
    m.feed(RingOnPlate("a", False), T0 + 3 * S)
    assert m.phase == "running"
    m.feed(RingOnPlate("b", True), T0 + 11 * S)
    assert m.result().completion_time_s == pytest.approx(10.0)


def test_collision_intervals_are_counted_and_summed_exactly() -> None:
    m = armed_on("a")
    m.feed(RingOnPlate("a", False), T0 + S)
    spans = [(2_000, 2_150), (5_500, 5_501), (9_000, 10_250)]  # ms after T0
    for on, off in spans:
        m.feed(RingTouchesWire(True), T0 + on * MS)
        assert m.alarm  # red light and buzzer while touching
        m.feed(RingTouchesWire(True), T0 + on * MS + 1 * MS)  # a repeated edge changes nothing
        m.feed(RingTouchesWire(False), T0 + off * MS)
        assert not m.alarm
    assert m.collisions_live(T0 + 11 * S) == (3, pytest.approx(1.401))
    m.feed(RingTouchesWire(True), T0 + 11 * S)  # a fourth contact, live: counted with its time so far
    live = m.live(T0 + 11 * S + 500 * MS)
    assert live["collisions"] == 4 and live["collision_time_s"] == pytest.approx(1.901) and live["alarm"]
    assert live["clock_s"] == pytest.approx(10.5)
    m.feed(RingTouchesWire(False), T0 + 11 * S + 500 * MS)
    m.feed(RingOnPlate("b", True), T0 + 12 * S)
    r = m.result()
    assert r.collisions == 4
    assert r.collision_time_s == pytest.approx(0.150 + 0.001 + 1.250 + 0.5, abs=1e-12)
    assert [t for c in r.intervals for t in (c.start_s, c.end_s)] == pytest.approx(
        [1.0, 1.15, 4.5, 4.501, 8.0, 9.25, 10.0, 10.5])
    assert r.success  # collisions never fail the wire task


def test_contacts_before_the_start_do_not_count() -> None:
    m = armed_on("b")
    m.feed(RingTouchesWire(True), T0 + 100 * MS)  # while being placed on the start plate
    assert m.alarm  # the buzzer still sounds: it is the physical circuit
    m.feed(RingTouchesWire(False), T0 + 400 * MS)
    m.feed(RingOnPlate("b", False), T0 + S)
    m.feed(RingOnPlate("a", True), T0 + 5 * S)
    r = m.result()
    assert r.collisions == 0 and r.collision_time_s == 0.0 and r.success


@pytest.mark.parametrize(("policy", "expected"), [("clip", (1, 0.5)), ("ignore", (0, 0.0))])
def test_contact_ongoing_at_the_start(policy: str, expected: tuple[int, float]) -> None:
    m = armed_on("a", WireScoringConfig(ongoing_contact_at_start=policy))
    m.feed(RingTouchesWire(True), T0 + 500 * MS)
    m.feed(RingOnPlate("a", False), T0 + S)  # clock starts while the ring touches the wire
    m.feed(RingTouchesWire(False), T0 + S + 500 * MS)
    m.feed(RingOnPlate("b", True), T0 + 3 * S)
    r = m.result()
    assert (r.collisions, r.collision_time_s) == (expected[0], pytest.approx(expected[1]))


def test_contact_going_on_at_the_finish_is_closed_there() -> None:
    m = armed_on("a")
    m.feed(RingOnPlate("a", False), T0 + S)
    m.feed(RingTouchesWire(True), T0 + 7 * S)
    m.feed(RingOnPlate("b", True), T0 + 8 * S)
    m.feed(RingTouchesWire(False), T0 + 9 * S)  # after the finish: does not extend the interval
    r = m.result()
    assert r.collisions == 1 and r.collision_time_s == pytest.approx(1.0)
    assert r.intervals[0].closed_by_finish
    assert not m.alarm


def test_start_hint_when_created_after_the_ring_was_placed() -> None:
    m = WireScoring()
    m.start(T0, on_plate="b")
    m.feed(RingOnPlate("b", False), T0 + 2 * S)
    m.feed(RingOnPlate("a", True), T0 + 4 * S)
    assert m.result().start_plate == "b" and m.result().completion_time_s == pytest.approx(2.0)


def test_unfinished_and_aborted_trials_and_bad_input() -> None:
    m = armed_on("a")
    m.feed(PinHitWrong("board", "board"), T0 + 20 * MS)  # a peg event is not a wire event
    m.feed(RingOnPlate("a", False), T0 + S)
    r = m.result()
    assert not r.success and r.completion_time_s is None
    m.feed(RingTouchesWire(True), T0 + 2 * S)
    m.abort(T0 + 3 * S)
    r = m.result()
    assert m.phase == "aborted" and not r.success and r.collisions == 1
    assert r.to_dict()["intervals"][0]["duration_s"] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        WireScoringConfig(ongoing_contact_at_start="maybe")
    w = WireScoring()
    w.start(T0)
    with pytest.raises(ValueError):
        w.tick(T0 - 1)
