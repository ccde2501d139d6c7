"""Peg scoring follows A3.4.1 with hand-built event sequences (no pybullet, no clock)."""

from __future__ import annotations

import pytest

from app.sim.events import PinHitWrong, PinOffButton, PinOnButton, RingTouchesWire
from app.tasks import PegScoring, PegScoringConfig, PressCriterion

MS = 1_000_000  # ns
S = 1_000_000_000
T0 = 5 * S  # an arbitrary monotonic origin: results must be relative to it


def hold(m: PegScoring, button: int, t0_ns: int, dur_ms: int, *, depth: float = 2.0, force: float = 3.0,
         step_ms: int = 1) -> int:
    """The pin on ``button`` for ``dur_ms`` (one level sample per 1 ms tick), then off. Returns the end time."""
    t = t0_ns
    for _ in range(0, dur_ms + 1, step_ms):
        m.feed(PinOnButton(button, depth, force), t)
        t += step_ms * MS
    m.feed(PinOffButton(button), t)
    return t


def started(config: PegScoringConfig | None = None) -> PegScoring:
    m = PegScoring(config)
    m.start(T0)
    return m


def test_leds_start_state_and_toggle_to_done() -> None:
    m = started()
    assert m.leds == ("off",) * 5
    hold(m, 2, T0 + 1 * S, 100)
    assert m.leds == ("off", "off", "on", "off", "off")
    m2 = started(PegScoringConfig(led_start="on"))
    assert m2.leds == ("on",) * 5
    hold(m2, 0, T0 + 1 * S, 100)
    assert m2.leds[0] == "off" and m2.done[0]


def test_clock_runs_from_first_light_to_last_light() -> None:
    m = started()
    # 2 s of approach before the first press: not on the clock.
    # Default press: depth >= 0.5 mm and dwell >= 30 ms -> counted 30 ms after the tip lands.
    presses_at = []
    t = T0 + 2 * S
    for button in (4, 0, 3, 1, 2):
        hold(m, button, t, 100)
        presses_at.append(t + 30 * MS)
        t += 7 * S
    r = m.result()
    assert r.completed and r.success and m.phase == "completed"
    assert m.live(t + 60 * S) == {"task": "peg", "phase": "completed", "clock_s": pytest.approx(28.0),
                                  "leds": ["on"] * 5, "done": 5, "wrong_hits": 0, "failed": False}
    assert r.order == (4, 0, 3, 1, 2)
    assert r.completion_time_s == pytest.approx((presses_at[-1] - presses_at[0]) / S, abs=1e-9)
    assert r.completion_time_s == pytest.approx(28.0)
    assert r.first_light_s == pytest.approx(2.030)
    assert [p.clock_s for p in r.presses] == pytest.approx([0.0, 7.0, 14.0, 21.0, 28.0])
    assert r.failure_reason is None and r.wrong_hits == ()


def test_graze_is_not_a_press() -> None:
    m = started()
    # Touches the top but pushes only 0.2 mm (< 0.5 mm): a graze.
    hold(m, 1, T0 + S, 200, depth=0.2)
    # Deep enough but only 10 ms on the top (< 30 ms dwell): a sweep across the button, a graze.
    hold(m, 1, T0 + 2 * S, 10, depth=3.0)
    assert m.result().presses == () and m.leds[1] == "off" and m.clock_s(T0 + 3 * S) == 0.0
    hold(m, 1, T0 + 4 * S, 40, depth=3.0)
    assert m.leds[1] == "on"


def test_press_criterion_options() -> None:
    force_only = PressCriterion(min_depth_mm=None, min_force_n=2.0, min_dwell_ms=None)
    m = started(PegScoringConfig(press=force_only))
    hold(m, 0, T0, 5, force=1.9)
    assert not m.done[0]
    hold(m, 0, T0 + S, 0, force=2.0)  # a single sample at 2 N is enough
    assert m.done[0]
    either = PressCriterion(min_depth_mm=1.0, min_force_n=None, min_dwell_ms=500.0, combine="any")
    m = started(PegScoringConfig(press=either))
    hold(m, 0, T0, 600, depth=0.1)  # long dwell, shallow: "any" accepts
    hold(m, 1, T0 + S, 0, depth=1.5)  # deep, instant: "any" accepts
    hold(m, 2, T0 + 2 * S, 100, depth=0.5)  # neither
    assert m.done[:3] == (True, True, False)
    with pytest.raises(ValueError):
        PressCriterion(min_depth_mm=None, min_force_n=None, min_dwell_ms=None)


def test_held_press_counts_once_and_repeat_press_changes_nothing() -> None:
    m = started()
    hold(m, 3, T0 + S, 5_000)  # held for 5 s: one press
    assert len(m.result().presses) == 1
    hold(m, 3, T0 + 10 * S, 100)  # pressed again after release: recorded as a repeat, LED stays done
    r = m.result()
    assert [p.repeat for p in r.presses] == [False, True]
    assert r.order == (3,) and m.leds[3] == "on"


def test_wrong_hits_count_onsets_and_fail_but_the_trial_runs_to_the_last_light() -> None:
    m = started(PegScoringConfig(wrong_areas=("peg_side", "board")))  # Fig. A12's reading: the plate too
    m.feed(PinHitWrong("board", "board"), T0 + S // 2)  # before the first light: still a wrong movement
    t = T0 + S
    for button in range(3):
        t = hold(m, button, t, 100) + S
    # One contact with peg 2's side that flickers in the physics for 30 ms: one hit.
    for k in range(4):
        m.feed(PinHitWrong("peg_side", "peg2"), t + k * 10 * MS)
    m.feed(PinHitWrong("peg_side", "peg2"), t + 2 * S)  # a new contact later: a second hit
    m.feed(PinHitWrong("peg_side", "peg4"), t + 2 * S + 5 * MS)  # another body at once: a third
    assert m.failed and m.phase == "running"
    t += 3 * S
    for button in (3, 4):
        t = hold(m, button, t, 100) + S
    r = m.result()
    assert r.completed and not r.success
    assert r.failure_reason == "wrong_hit" and r.failure_reasons == ("wrong_hit",)
    assert [(h.kind, h.body) for h in r.wrong_hits] == [
        ("board", "board"), ("peg_side", "peg2"), ("peg_side", "peg2"), ("peg_side", "peg4")]
    assert r.wrong_hits[0].t_s == pytest.approx(0.5) and r.wrong_hits[0].clock_s == 0.0
    assert r.failed_at_s == pytest.approx(0.5)
    # After the last light the trial is over: nothing more counts.
    m.feed(PinHitWrong("board", "board"), t + S)
    assert m.result().n_wrong_hits == 4


def test_fail_past_five_minutes_and_continue_to_last_light() -> None:
    m = started()
    first = T0 + S
    hold(m, 0, first, 100)
    first_light = first + 30 * MS
    hold(m, 1, first + 100 * S, 100)
    m.tick(first_light + 300 * S)  # exactly 5 minutes on the clock: not yet failed (within 5 minutes)
    assert not m.failed
    m.tick(first_light + 300 * S + 1 * MS)  # past 5 minutes
    assert m.failed and m.phase == "running"
    for i, button in enumerate((2, 3, 4)):
        hold(m, button, first + (320 + 10 * i) * S, 100)
    r = m.result()
    assert r.completed and not r.success and r.failure_reason == "time_limit"
    assert r.completion_time_s == pytest.approx(340.0)
    assert r.failed_at_s == pytest.approx((first_light - T0) / S + 300.0)


def test_completion_at_exactly_the_limit_succeeds_just_over_fails() -> None:
    def run(last_after_s: float) -> bool:
        m = started(PegScoringConfig(press=PressCriterion(min_depth_mm=1.0, min_dwell_ms=None)))
        for i in range(4):
            hold(m, i, T0 + i * S, 0)
        hold(m, 4, T0 + round(last_after_s * S), 0)
        r = m.result()
        assert r.completed
        return r.success

    assert run(300.0)
    assert not run(300.001)


def test_time_limit_from_trial_start_option() -> None:
    m = started(PegScoringConfig(time_limit_s=60.0, time_limit_from="trial_start"))
    m.tick(T0 + 61 * S)  # no light yet, but 61 s since the start
    assert m.failed and m.result().failure_reason == "time_limit"
    m2 = started(PegScoringConfig(time_limit_s=60.0))
    m2.tick(T0 + 61 * S)  # the report's clock has not started
    assert not m2.failed


def test_ignores_before_start_other_events_and_rejects_bad_input() -> None:
    m = PegScoring()
    m.feed(PinOnButton(0, 5.0, 5.0), T0)  # not started: ignored
    m.start(T0)
    m.feed(RingTouchesWire(True), T0 + S)  # a wire event is not a peg event
    assert m.result().presses == () and not m.failed
    with pytest.raises(ValueError):
        m.feed(PinOnButton(5, 1.0, 1.0), T0 + 2 * S)
    with pytest.raises(ValueError):
        m.tick(T0)  # time went backwards
    with pytest.raises(RuntimeError):
        m.start(T0 + 3 * S)


def test_abort_is_a_failure_and_result_serialises() -> None:
    m = started()
    hold(m, 0, T0, 100)
    m.abort(T0 + 10 * S)
    r = m.result()
    assert m.phase == "aborted" and not r.completed and not r.success and r.completion_time_s is None
    assert r.failure_reason == "aborted"
    d = r.to_dict()
    assert d["n_wrong_hits"] == 0 and d["presses"][0]["button_id"] == 0


def test_by_default_only_the_pegs_are_wrong_areas_as_the_text_of_a3_4_1_says() -> None:
    """"without wrongly hitting the peg"; "movements which hit the pegs": a plate touch is not one."""
    m = started()
    assert m.config.wrong_areas == ("peg_side",)
    m.feed(PinHitWrong("board", "board"), T0 + S)
    assert not m.failed and m.result().n_wrong_hits == 0
    m.feed(PinHitWrong("peg_side", "peg1"), T0 + 2 * S)
    assert m.failed and m.result().n_wrong_hits == 1
    with pytest.raises(ValueError, match="wrong_areas"):
        PegScoringConfig(wrong_areas=())
