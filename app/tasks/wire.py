"""Wire-task scoring (report A3.4.2) as a pure state machine fed with contact events and caller times.

Why a pure machine: like :mod:`app.tasks.peg`, the scoring is the measurement, so it follows A3.4.2 to the
letter and is tested with hand-built event sequences, no pybullet and no clock.

The rules, from A3.4.2 and SPEC §7:

- Either end plate may be the start (A3.4.2 (1) "Both sides of plate can be start/end points"): the start
  plate is whichever plate the ring leaves first after :meth:`WireScoring.start`; the other one is the
  finish. The clock starts at that leaving and stops when the ring touches the finish plate.
  Touching the start plate again on the way does nothing (the clock keeps running).
- Each ring-wire contact is a collision: an interval from :class:`~app.sim.events.RingTouchesWire`
  ``touching=True`` to the next ``False``. The result has the count, the summed duration and the list.
- Contacts before the clock starts do not count (the ring is being placed on the start plate). A contact
  already going on when the clock starts is counted from the clock start by default
  (:attr:`WireScoringConfig.ongoing_contact_at_start` = ``"clip"``), since the ring is then moving along
  the wire and the buzzer is sounding; ``"ignore"`` drops it. A contact still going on at the finish is
  closed at the finish instant.
- The red light and buzzer follow the ring-wire circuit (on while touching), at any phase, as on the
  physical board.
- The task continues whatever the collisions ("All trials should be completed"): success is reaching the
  finish plate; collisions are reported beside it.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Literal

from app.sim.events import PlateId, RingOnPlate, RingTouchesWire, SimEvent
from app.tasks.clock import Stopwatch, ns_to_s

logger = logging.getLogger(__name__)

WirePhase = Literal["idle", "armed", "running", "completed", "aborted"]
_OTHER: dict[PlateId, PlateId] = {"a": "b", "b": "a"}


@dataclass(frozen=True, slots=True)
class WireScoringConfig:
    """Options of the wire scoring where A3.4.2 leaves a choice."""

    ongoing_contact_at_start: Literal["clip", "ignore"] = "clip"
    """A ring-wire contact already on when the clock starts: count it from the clock start, or drop it."""

    def __post_init__(self) -> None:
        if self.ongoing_contact_at_start not in ("clip", "ignore"):
            raise ValueError(
                f"ongoing_contact_at_start must be 'clip' or 'ignore', got {self.ongoing_contact_at_start!r}"
            )


@dataclass(frozen=True, slots=True)
class Collision:
    """One ring-wire contact on the task clock (seconds from the clock start)."""

    start_s: float
    end_s: float
    duration_s: float
    start_ns: int
    end_ns: int
    closed_by_finish: bool = False
    """Still touching when the ring reached the finish plate (closed there)."""


@dataclass(frozen=True, slots=True)
class WireResult:
    """The A3.4.2 record of one trial (JSON-ready through :meth:`to_dict`)."""

    phase: WirePhase
    success: bool
    """The ring went from the start plate to the finish plate (collisions do not fail a trial)."""
    completion_time_s: float | None
    """Leaving the start plate to touching the finish plate; None until then."""
    start_plate: PlateId | None
    finish_plate: PlateId | None
    collisions: int
    collision_time_s: float
    """Summed duration of the collision intervals."""
    intervals: tuple[Collision, ...]
    started_at_s: float | None
    """When the ring left the start plate, seconds after :meth:`WireScoring.start`."""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


class WireScoring:
    """Feed :meth:`feed` with each contact event and :meth:`tick` per control tick, both with now_ns."""

    def __init__(self, config: WireScoringConfig | None = None) -> None:
        self.config = config or WireScoringConfig()
        self._phase: WirePhase = "idle"
        self._armed_ns: int | None = None
        self._last_ns: int | None = None
        self._clock = Stopwatch()
        self._on_plate: dict[PlateId, bool] = {"a": False, "b": False}
        self._touching = False
        self._start_plate: PlateId | None = None
        self._open_ns: int | None = None
        self._intervals: list[Collision] = []

    @property
    def last_ns(self) -> int | None:
        """The latest moment fed (start, tick or event): a later event may not be stamped before it."""
        return self._last_ns

    # -- driving --------------------------------------------------------------------------------------
    def start(self, now_ns: int, *, on_plate: PlateId | None = None, wire_touching: bool = False) -> None:
        """Arm the trial. ``on_plate`` / ``wire_touching`` give the contact state at this instant when the
        machine is created after the sim reported it (events are edges, so it would otherwise be missed)."""
        if self._phase != "idle":
            raise RuntimeError(f"WireScoring.start: trial already {self._phase}")
        if on_plate is not None and on_plate not in _OTHER:
            raise ValueError(f"on_plate must be 'a', 'b' or None, got {on_plate!r}")
        self._armed_ns = self._last_ns = now_ns
        if on_plate is not None:
            self._on_plate[on_plate] = True
        self._touching = self._touching or wire_touching
        self._phase = "armed"

    def abort(self, now_ns: int) -> None:
        """The experimenter stopped the trial before the finish."""
        if self._phase in ("armed", "running"):
            self._advance(now_ns)
            self._close_interval(now_ns, by_finish=False)
            self._clock.stop(now_ns)
            self._phase = "aborted"

    def tick(self, now_ns: int) -> None:
        if self._phase in ("armed", "running"):
            self._advance(now_ns)

    def feed(self, event: SimEvent, now_ns: int) -> None:
        """Apply one event at ``now_ns``. Before :meth:`start` only the light/buzzer state is tracked."""
        if self._phase in ("armed", "running"):
            self._advance(now_ns)
        if isinstance(event, RingTouchesWire):
            self._on_wire(event.touching, now_ns)
        elif isinstance(event, RingOnPlate):
            self._on_plate_event(event, now_ns)

    def feed_all(self, events: list[SimEvent] | tuple[SimEvent, ...], now_ns: int) -> None:
        for ev in events:
            self.feed(ev, now_ns)
        self.tick(now_ns)

    # -- reading --------------------------------------------------------------------------------------
    @property
    def phase(self) -> WirePhase:
        return self._phase

    @property
    def collision_count(self) -> int:
        """Closed collisions so far (one still touching is counted when it ends)."""
        return len(self._intervals)

    @property
    def intervals(self) -> tuple[Collision, ...]:
        """The closed collisions so far, in order (the loop records each one as it ends)."""
        return tuple(self._intervals)

    @property
    def alarm(self) -> bool:
        """Red light and buzzer: on while the ring touches the wire (the physical circuit)."""
        return self._touching

    def clock_s(self, now_ns: int) -> float:
        return self._clock.elapsed_s(now_ns)

    def collisions_live(self, now_ns: int) -> tuple[int, float]:
        """(count, summed seconds) including a collision going on now, for the live display."""
        n = len(self._intervals)
        total = sum(c.end_ns - c.start_ns for c in self._intervals)
        if self._open_ns is not None:
            n += 1
            total += max(0, now_ns - self._open_ns)
        return n, ns_to_s(total)

    def live(self, now_ns: int) -> dict[str, object]:
        """The state for the station's 30 Hz websocket and the 3D view (JSON-ready)."""
        n, total = self.collisions_live(now_ns)
        return {
            "task": "wire", "phase": self._phase, "clock_s": self.clock_s(now_ns), "alarm": self._touching,
            "collisions": n, "collision_time_s": total, "start_plate": self._start_plate,
        }

    def result(self) -> WireResult:
        done = self._phase == "completed"
        start_ns = self._clock.start_ns
        return WireResult(
            phase=self._phase,
            success=done,
            completion_time_s=self._clock.elapsed_s(self._last_ns or 0) if done else None,
            start_plate=self._start_plate,
            finish_plate=_OTHER[self._start_plate] if self._start_plate is not None else None,
            collisions=len(self._intervals),
            collision_time_s=ns_to_s(sum(c.end_ns - c.start_ns for c in self._intervals)),
            intervals=tuple(self._intervals),
            started_at_s=ns_to_s(start_ns - self._armed_ns) if start_ns is not None and self._armed_ns is not None
            else None,
        )

    # -- internals ------------------------------------------------------------------------------------
    def _advance(self, now_ns: int) -> None:
        assert self._last_ns is not None
        if now_ns < self._last_ns:
            raise ValueError(f"time went backwards: {now_ns} < {self._last_ns} ns")
        self._last_ns = now_ns

    def _on_wire(self, touching: bool, now_ns: int) -> None:
        if touching == self._touching:
            return  # repeated edge: nothing changes
        self._touching = touching
        if self._phase != "running":
            return  # before the start (or after the end) contacts do not count
        if touching:
            self._open_ns = now_ns
        else:
            self._close_interval(now_ns, by_finish=False)

    def _on_plate_event(self, ev: RingOnPlate, now_ns: int) -> None:
        if ev.plate not in _OTHER:
            raise ValueError(f"unknown plate {ev.plate!r}")
        self._on_plate[ev.plate] = ev.touching
        if self._phase == "armed" and not ev.touching:
            # Leaving a plate starts the clock; a False without a seen True still means the ring was on it.
            self._start_plate = ev.plate
            self._clock.start(now_ns)
            self._phase = "running"
            logger.debug("wire clock started leaving plate %s", ev.plate)
            if self._touching and self.config.ongoing_contact_at_start == "clip":
                self._open_ns = now_ns
        elif self._phase == "running" and ev.touching and ev.plate == _OTHER[self._start_plate or "a"]:
            self._close_interval(now_ns, by_finish=True)
            self._clock.stop(now_ns)
            self._phase = "completed"
            logger.debug("wire finished on plate %s", ev.plate)

    def _close_interval(self, now_ns: int, *, by_finish: bool) -> None:
        if self._open_ns is None:
            return
        start_clock = self._clock.start_ns
        assert start_clock is not None
        self._intervals.append(
            Collision(
                start_s=ns_to_s(self._open_ns - start_clock),
                end_s=ns_to_s(now_ns - start_clock),
                duration_s=ns_to_s(now_ns - self._open_ns),
                start_ns=self._open_ns,
                end_ns=now_ns,
                closed_by_finish=by_finish,
            )
        )
        self._open_ns = None
