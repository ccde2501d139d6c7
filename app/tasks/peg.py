"""Peg-task scoring (report A3.4.1) as a pure state machine fed with contact events and caller times.

Why a pure machine: the scoring is what the study measures, so it must follow A3.4.1 to the letter and be
tested exactly without pybullet, a serial port or a wall clock. The control loop feeds it the events of
:mod:`app.sim.events` with the tick's ``time.monotonic_ns()``; a recording can be replayed through it.

The rules, from A3.4.1 and SPEC §7:

- Five pegs, each topped by an LED button. All LEDs start in one state (the report says "lightened/closed":
  :attr:`PegScoringConfig.led_start` chooses which); a counted press switches that button's LED to the
  other state and marks it done. A press on a button already done is recorded as a repeat and changes
  nothing (no requirement on order, A3.4.1 "Procedure").
- A press is the pin tip on a button top that is a press, not a graze: :class:`PressCriterion` (peak depth,
  peak force proxy, dwell since the contact began; combined with "all" or "any"). One contact - from the
  first :class:`~app.sim.events.PinOnButton` to the :class:`~app.sim.events.PinOffButton` - counts at most
  once, however long it is held.
- The clock: time 0 at the first light (first counted press), end at the last light (A3.4.1 (1)).
- A wrong hit is a pin contact with a wrong area. A3.4.1's text names the pegs only ("without wrongly
  hitting the peg", "movements which hit the pegs"); Figure A12's "wrong and correct area" is not in the
  text, so the board plate is a wrong area only when :attr:`PegScoringConfig.wrong_areas` (from the study
  definition) says so. The sim emits one :class:`~app.sim.events.PinHitWrong` per contact onset with
  either. Contact flicker (the physics engine losing and
  regaining one touching contact over a few ticks) is merged by a per-body debounce, so a hit while
  touching continuously counts once. Wrong hits count from :meth:`PegScoring.start` (a hit before the first
  light is still a wrong movement) until the last light.
- The trial fails on a wrong hit or when the clock passes the time limit (5 minutes, > 300 s; exactly
  300 s is "within 5 minutes"), and a failed trial still runs until the last light (A3.4.1 "Once the trial
  fails, the subject will continue until the task is completed").
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Literal

from app.sim.events import (
    ButtonClosed,
    ButtonOpened,
    PinHitWrong,
    PinOffButton,
    PinOnButton,
    SimEvent,
    WrongKind,
)
from app.tasks.clock import Stopwatch, ns_to_s, s_to_ns

logger = logging.getLogger(__name__)

LedState = Literal["off", "on"]
PegPhase = Literal["idle", "running", "completed", "aborted"]
PegFailure = Literal["wrong_hit", "time_limit", "aborted"]
Combine = Literal["all", "any"]


@dataclass(frozen=True, slots=True)
class PressCriterion:
    """What makes a pin contact on a button top a press rather than a graze (each threshold optional).

    Peak depth and peak force are the largest seen since the contact began; dwell is the time since the
    contact's first sample. ``combine="all"`` needs every set threshold met, ``"any"`` needs one.
    """

    min_depth_mm: float | None = 0.5
    """Button travel the tip must push (a graze rests on the top at ~0 mm); None: not checked."""
    min_force_n: float | None = None
    """Force proxy (N, from depth and the button's spring in the sim); None: not checked."""
    min_dwell_ms: float | None = 30.0
    """How long the tip must stay on the top (a sweep across a button is a graze); None: not checked."""
    combine: Combine = "all"

    def __post_init__(self) -> None:
        checks = (self.min_depth_mm, self.min_force_n, self.min_dwell_ms)
        if all(c is None for c in checks):
            raise ValueError("PressCriterion needs at least one of min_depth_mm, min_force_n, min_dwell_ms")
        if any(c is not None and c < 0 for c in checks):
            raise ValueError(f"PressCriterion thresholds must be >= 0, got {checks}")
        if self.combine not in ("all", "any"):
            raise ValueError(f"combine must be 'all' or 'any', got {self.combine!r}")

    def met(self, *, depth_mm: float, force_n: float, dwell_ms: float) -> bool:
        results = []
        if self.min_depth_mm is not None:
            results.append(depth_mm >= self.min_depth_mm)
        if self.min_force_n is not None:
            results.append(force_n >= self.min_force_n)
        if self.min_dwell_ms is not None:
            results.append(dwell_ms >= self.min_dwell_ms)
        return all(results) if self.combine == "all" else any(results)


@dataclass(frozen=True, slots=True)
class PegScoringConfig:
    """One peg trial's rules; the time limit comes from the study definition (SPEC §7: 5 minutes)."""

    n_buttons: int = 5
    """Pegs with an LED button on the board (A3.4.1: five)."""
    led_start: LedState = "off"
    """LED state at the start; a press switches it to the other one (the report: "lightened/closed")."""
    press: PressCriterion = field(default_factory=PressCriterion)
    time_limit_s: float = 300.0
    """A success needs all lights done within this (A3.4.1: 5 minutes); the trial continues past it."""
    time_limit_from: Literal["first_light", "trial_start"] = "first_light"
    """What the limit is measured from: the report's clock starts at the first light (A3.4.1 (1))."""
    wrong_hit_debounce_ms: float = 50.0
    """A new hit on the same body this soon after the previous one is the same contact flickering."""
    wrong_areas: tuple[WrongKind, ...] = ("peg_side",)
    """What a wrong hit is: the pegs (A3.4.1's text); add "board" for the plate too (Fig. A12's reading)."""

    def __post_init__(self) -> None:
        if self.n_buttons < 1:
            raise ValueError(f"n_buttons must be >= 1, got {self.n_buttons}")
        if self.led_start not in ("off", "on"):
            raise ValueError(f"led_start must be 'off' or 'on', got {self.led_start!r}")
        if not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s}")
        if self.time_limit_from not in ("first_light", "trial_start"):
            raise ValueError(f"time_limit_from must be 'first_light' or 'trial_start', got {self.time_limit_from!r}")
        if self.wrong_hit_debounce_ms < 0:
            raise ValueError(f"wrong_hit_debounce_ms must be >= 0, got {self.wrong_hit_debounce_ms}")
        if not self.wrong_areas or not set(self.wrong_areas) <= {"peg_side", "board"}:
            raise ValueError(f"wrong_areas must be peg_side and/or board, got {self.wrong_areas!r}")


@dataclass(frozen=True, slots=True)
class Press:
    """One counted press. ``t_s`` is from the trial start; ``clock_s`` on the task clock (first light = 0)."""

    button_id: int
    t_ns: int
    t_s: float
    clock_s: float
    depth_mm: float
    force_n: float
    dwell_ms: float
    repeat: bool
    """True when the button was already done (recorded, changes nothing)."""


@dataclass(frozen=True, slots=True)
class WrongHit:
    """One wrong movement: the pin touched a peg side or the board (Fig. A12)."""

    kind: WrongKind
    body: str
    t_ns: int
    t_s: float
    clock_s: float


@dataclass(frozen=True, slots=True)
class PegResult:
    """The A3.4.1 record of one trial (JSON-ready through :meth:`to_dict`)."""

    phase: PegPhase
    completed: bool
    """All lights done (the task ends there, success or not)."""
    success: bool
    """Completed, no wrong hit, and within the time limit."""
    completion_time_s: float | None
    """First light to last light (A3.4.1 (1)); None until completed."""
    first_light_s: float | None
    """First light, seconds after the trial start."""
    wrong_hits: tuple[WrongHit, ...]
    presses: tuple[Press, ...]
    """Every counted press in order, repeats included."""
    order: tuple[int, ...]
    """Buttons in the order they were done (first press of each)."""
    failure_reason: PegFailure | None
    """The first reason the trial failed (None while not failed)."""
    failure_reasons: tuple[PegFailure, ...]
    failed_at_s: float | None
    leds: tuple[LedState, ...]

    @property
    def n_wrong_hits(self) -> int:
        return len(self.wrong_hits)

    def to_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["n_wrong_hits"] = self.n_wrong_hits
        return out


@dataclass(slots=True)
class _Contact:
    onset_ns: int
    peak_depth_mm: float = 0.0
    peak_force_n: float = 0.0
    counted: bool = False


class PegScoring:
    """Feed :meth:`feed` with each contact event and :meth:`tick` once per control tick, both with now_ns.

    Events before :meth:`start` or after the trial ended are ignored (the pin may still rest on the last
    button); times must not go backwards.
    """

    def __init__(self, config: PegScoringConfig | None = None) -> None:
        self.config = config or PegScoringConfig()
        self._start_ns: int | None = None
        self._last_ns: int | None = None
        self._phase: PegPhase = "idle"
        self._clock = Stopwatch()
        self._done = [False] * self.config.n_buttons
        self._contacts: dict[int, _Contact] = {}
        self._presses: list[Press] = []
        self._order: list[int] = []
        self._wrong: list[WrongHit] = []
        self._last_wrong_ns: dict[str, int] = {}
        self._failures: list[PegFailure] = []
        self._failed_at_ns: int | None = None

    @property
    def last_ns(self) -> int | None:
        """The latest moment fed (start, tick or event): a later event may not be stamped before it."""
        return self._last_ns

    # -- driving --------------------------------------------------------------------------------------
    def start(self, now_ns: int) -> None:
        """Begin the trial (the subject may move). Wrong hits count from here, the clock from the first light."""
        if self._phase != "idle":
            raise RuntimeError(f"PegScoring.start: trial already {self._phase}")
        self._start_ns = now_ns
        self._last_ns = now_ns
        self._phase = "running"

    def abort(self, now_ns: int) -> None:
        """The experimenter stopped the trial before the last light (recorded as failed: "aborted")."""
        if self._phase == "running":
            self._advance(now_ns)
            self._fail("aborted", now_ns)
            self._phase = "aborted"

    def tick(self, now_ns: int) -> None:
        """Advance time with no event (detects passing the time limit while nothing happens)."""
        if self._phase == "running":
            self._advance(now_ns)
            self._check_time_limit(now_ns)

    def feed(self, event: SimEvent, now_ns: int) -> None:
        """Apply one contact event stamped at ``now_ns``; non-peg events are ignored."""
        if self._phase != "running":
            return
        self._advance(now_ns)
        if isinstance(event, PinOnButton):
            self._on_button(event, now_ns)
        elif isinstance(event, PinOffButton | ButtonOpened):
            self._check_id(event.button_id)
            self._contacts.pop(event.button_id, None)
        elif isinstance(event, ButtonClosed):  # a board's switch: the press is the button's own
            self._check_id(event.button_id)
            if event.button_id not in self._contacts:
                self._contacts[event.button_id] = _Contact(onset_ns=now_ns)
                self._count_press(event.button_id, now_ns, depth_mm=0.0, force_n=0.0, dwell_ms=0.0)
        elif isinstance(event, PinHitWrong):
            self._on_wrong(event, now_ns)
        self._check_time_limit(now_ns)

    def feed_all(self, events: list[SimEvent] | tuple[SimEvent, ...], now_ns: int) -> None:
        """Apply one tick's events in order, then :meth:`tick`."""
        for ev in events:
            self.feed(ev, now_ns)
        self.tick(now_ns)

    # -- reading --------------------------------------------------------------------------------------
    @property
    def phase(self) -> PegPhase:
        return self._phase

    @property
    def leds(self) -> tuple[LedState, ...]:
        start = self.config.led_start
        other: LedState = "on" if start == "off" else "off"
        return tuple(other if d else start for d in self._done)

    @property
    def done(self) -> tuple[bool, ...]:
        return tuple(self._done)

    @property
    def wrong_hit_count(self) -> int:
        return len(self._wrong)

    @property
    def wrong_hits(self) -> tuple[WrongHit, ...]:
        """The wrong hits so far, in order (the loop records each one as it happens)."""
        return tuple(self._wrong)

    @property
    def failed(self) -> bool:
        return bool(self._failures)

    def clock_s(self, now_ns: int) -> float:
        """The task clock for display: 0 until the first light, then live, fixed at the last light."""
        return self._clock.elapsed_s(now_ns)

    def live(self, now_ns: int) -> dict[str, object]:
        """The state for the station's 30 Hz websocket and the 3D view (JSON-ready)."""
        return {
            "task": "peg", "phase": self._phase, "clock_s": self.clock_s(now_ns), "leds": list(self.leds),
            "done": sum(self._done), "wrong_hits": len(self._wrong), "failed": self.failed,
        }

    def result(self) -> PegResult:
        completed = self._phase == "completed"
        first = self._clock.start_ns
        return PegResult(
            phase=self._phase,
            completed=completed,
            success=completed and not self._failures,
            completion_time_s=self._clock.elapsed_s(self._last_ns or 0) if completed else None,
            first_light_s=self._t_s(first) if first is not None else None,
            wrong_hits=tuple(self._wrong),
            presses=tuple(self._presses),
            order=tuple(self._order),
            failure_reason=self._failures[0] if self._failures else None,
            failure_reasons=tuple(self._failures),
            failed_at_s=self._t_s(self._failed_at_ns) if self._failed_at_ns is not None else None,
            leds=self.leds,
        )

    # -- internals ------------------------------------------------------------------------------------
    def _advance(self, now_ns: int) -> None:
        assert self._last_ns is not None
        if now_ns < self._last_ns:
            raise ValueError(f"time went backwards: {now_ns} < {self._last_ns} ns")
        self._last_ns = now_ns

    def _t_s(self, t_ns: int) -> float:
        assert self._start_ns is not None
        return ns_to_s(t_ns - self._start_ns)

    def _check_id(self, button_id: int) -> None:
        if not 0 <= button_id < self.config.n_buttons:
            raise ValueError(f"button_id {button_id} out of range 0..{self.config.n_buttons - 1}")

    def _on_button(self, ev: PinOnButton, now_ns: int) -> None:
        self._check_id(ev.button_id)
        c = self._contacts.get(ev.button_id)
        if c is None:
            c = self._contacts[ev.button_id] = _Contact(onset_ns=now_ns)
        c.peak_depth_mm = max(c.peak_depth_mm, ev.depth_mm)
        c.peak_force_n = max(c.peak_force_n, ev.force_proxy)
        if c.counted:
            return  # a held press counts once
        dwell_ms = (now_ns - c.onset_ns) / 1e6
        if not self.config.press.met(depth_mm=c.peak_depth_mm, force_n=c.peak_force_n, dwell_ms=dwell_ms):
            return
        c.counted = True
        self._count_press(ev.button_id, now_ns, depth_mm=c.peak_depth_mm, force_n=c.peak_force_n, dwell_ms=dwell_ms)

    def _count_press(self, button_id: int, now_ns: int, *, depth_mm: float, force_n: float, dwell_ms: float) -> None:
        repeat = self._done[button_id]
        if not repeat:
            self._done[button_id] = True
            self._order.append(button_id)
            self._clock.start(now_ns)  # first light: time 0 (no-op afterwards)
        self._presses.append(
            Press(
                button_id=button_id,
                t_ns=now_ns,
                t_s=self._t_s(now_ns),
                clock_s=self._clock.elapsed_s(now_ns),
                depth_mm=depth_mm,
                force_n=force_n,
                dwell_ms=dwell_ms,
                repeat=repeat,
            )
        )
        logger.debug("peg press button=%d repeat=%s t=%.3fs", button_id, repeat, self._t_s(now_ns))
        if all(self._done):
            self._clock.stop(now_ns)  # last light: the end
            self._check_time_limit(now_ns)
            self._phase = "completed"

    def _on_wrong(self, ev: PinHitWrong, now_ns: int) -> None:
        if ev.kind not in self.config.wrong_areas:
            logger.debug("pin touched %s (%s): not a wrong area in this study", ev.body, ev.kind)
            return
        last = self._last_wrong_ns.get(ev.body)
        self._last_wrong_ns[ev.body] = now_ns  # sliding: a continuously flickering contact stays one hit
        if last is not None and now_ns - last <= s_to_ns(self.config.wrong_hit_debounce_ms / 1000):
            return
        self._wrong.append(
            WrongHit(kind=ev.kind, body=ev.body, t_ns=now_ns, t_s=self._t_s(now_ns),
                     clock_s=self._clock.elapsed_s(now_ns))
        )
        self._fail("wrong_hit", now_ns)

    def _limit_clock_ns(self, now_ns: int) -> int | None:
        if self.config.time_limit_from == "trial_start":
            assert self._start_ns is not None
            stop_ns = self._clock.stop_ns  # set once the clock stopped (TaskClock.stopped)
            end = stop_ns if stop_ns is not None else now_ns
            return end - self._start_ns
        return self._clock.elapsed_ns(now_ns) if self._clock.started else None

    def _check_time_limit(self, now_ns: int) -> None:
        if "time_limit" in self._failures:
            return
        t = self._limit_clock_ns(now_ns)
        limit_ns = s_to_ns(self.config.time_limit_s)
        if t is not None and t > limit_ns:
            # Failed at the instant the limit passed, not at the tick that noticed it.
            self._fail("time_limit", now_ns - (t - limit_ns))

    def _fail(self, reason: PegFailure, at_ns: int) -> None:
        if reason in self._failures:
            return
        self._failures.append(reason)
        if self._failed_at_ns is None or at_ns < self._failed_at_ns:
            self._failed_at_ns = at_ns
        logger.info("peg trial failed: %s at %.3fs", reason, self._t_s(at_ns))
