"""A task board's frames as scoring events: the same scoring whether the board is a Mega or virtual.

SPEC §5 ``BOARD`` frames carry levels (the pegs' buttons held, the ring touching the wire); scoring
wants edges (`app.sim.events`): a peg button closing is a press (`ButtonClosed`), opening ends it
(`ButtonOpened`), the wire circuit closing or opening is `RingTouchesWire`. `BoardEvents` keeps the
previous frame and turns each new one into the edges between them, stamped with the frame's arrival
time; the first frame of a run only sets the levels (a button already held when the run starts is no
press). A board sends every change at once, so each edge has a frame of its own, however short.
Pure: no link, no clock.
"""

from __future__ import annotations

from app.sim.events import ButtonClosed, ButtonOpened, RingTouchesWire, SimEvent
from hardware import protocol

# what a board reports, and so what scoring takes from it instead of the simulation's contacts
BOARD_EVENT_TYPES = (ButtonClosed, ButtonOpened, RingTouchesWire)


class BoardEvents:
    """`feed(frame, t_ns)` for each BOARD frame in order; returns the edges it shows, as (t_ns, event)."""

    def __init__(self) -> None:
        self._pressed: int | None = None
        self._touching = False
        self.frames = 0

    def restart(self, frame: protocol.Board | None) -> None:
        """A run starts: the levels now (the latest frame, or none yet) are the baseline, not events."""
        self._pressed = None if frame is None else frame.pressed
        self._touching = bool(frame is not None and frame.wire & protocol.WIRE_TOUCHING)

    def feed(self, frame: protocol.Board, t_ns: int) -> list[tuple[int, SimEvent]]:
        self.frames += 1
        touching = bool(frame.wire & protocol.WIRE_TOUCHING)
        if self._pressed is None:
            self._pressed, self._touching = frame.pressed, touching
            return []
        out: list[tuple[int, SimEvent]] = []
        changed = frame.pressed ^ self._pressed
        for i in range(protocol.BOARD_PEGS):
            bit = 1 << i
            if changed & bit:
                out.append((t_ns, ButtonClosed(i) if frame.pressed & bit else ButtonOpened(i)))
        if touching != self._touching:
            out.append((t_ns, RingTouchesWire(touching)))
        self._pressed, self._touching = frame.pressed, touching
        return out
