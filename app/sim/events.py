"""Typed contact events, from the simulation or a task board, for the pure scoring state machines.

Why a module of its own: the scoring machines (``app/tasks``) must be testable without pybullet, so the
only thing they share with the simulation is this vocabulary of small frozen dataclasses. The events
carry no timestamps: the control loop stamps them (``time.monotonic_ns()``) when it feeds them to scoring.

Emission rules (``app.sim.contacts.ContactTracker.update`` returns the events of one control tick, in this
order: wrong hits, button samples, button releases, wire, plates):

- :class:`PinOnButton` is a *level* sample: one per tick for every button whose top the pin tip is on
  (tip inside the 12 mm disc and at or below the top surface). The scoring machine decides what counts as
  a press (depth, force proxy or dwell: its configuration). :class:`PinOffButton` is emitted once, on the
  tick the tip leaves a button it was on, so dwell timers can be reset without inferring gaps.
- :class:`PinHitWrong` is an *edge*: emitted once when the tool starts touching a wrong area (a peg's
  side or the board); a new event needs the contact to end first. Each event is one wrong hit.
- :class:`RingTouchesWire` and :class:`RingOnPlate` are *edges*: emitted when the touching state
  changes (``touching=True`` on first contact, ``False`` on release). A collision interval is the time
  from a ``True`` to the next ``False``.

``ArmSim.reset()`` clears every state to "not touching" and returns, in its ArmState, the events of the
new pose as edges from that clear state (a ring placed on plate "a" yields ``RingOnPlate("a", True)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

WrongKind = Literal["peg_side", "board"]
PlateId = Literal["a", "b"]


@dataclass(frozen=True, slots=True)
class PinOnButton:
    """The pin tip is on the top of button ``button_id`` this tick (level sample).

    ``button_id`` is the index of the peg (0..4, in the board's peg order: heights 60, 40, 35, 25, 20 mm).
    ``depth_mm`` >= 0 is how far the tip is below the button's top surface (the button travel used).
    ``force_proxy`` is the contact force in newtons implied by that depth through the button's
    spring stiffness (the arm is position-controlled, so there is no simulated force).
    """

    button_id: int
    depth_mm: float
    force_proxy: float


@dataclass(frozen=True, slots=True)
class PinOffButton:
    """The pin tip left the top of ``button_id`` this tick (edge; follows the last PinOnButton)."""

    button_id: int


@dataclass(frozen=True, slots=True)
class PinHitWrong:
    """The tool started touching a wrong area (edge): a peg side, or the board plate.

    ``body`` names what was hit, e.g. ``"peg2"`` or ``"board"``, for the record.
    """

    kind: WrongKind
    body: str


@dataclass(frozen=True, slots=True)
class RingTouchesWire:
    """The ring started (``touching=True``) or stopped (``False``) touching the wire (edge)."""

    touching: bool


@dataclass(frozen=True, slots=True)
class RingOnPlate:
    """The ring started or stopped touching end plate ``plate`` ("a" at the path start, "b" at the end)."""

    plate: PlateId
    touching: bool


@dataclass(frozen=True, slots=True)
class ButtonClosed:
    """A task board's peg button ``button_id`` closed its switch (edge): a press, as the board's Mega
    reports it (SPEC §5 ``BOARD``, `app.tasks.board_events`). The button's own travel is the criterion."""

    button_id: int


@dataclass(frozen=True, slots=True)
class ButtonOpened:
    """A task board's peg button ``button_id`` opened again (edge; follows its ButtonClosed)."""

    button_id: int


SimEvent = PinOnButton | PinOffButton | PinHitWrong | RingTouchesWire | RingOnPlate | ButtonClosed | ButtonOpened

__all__ = [
    "ButtonClosed",
    "ButtonOpened",
    "PinHitWrong",
    "PinOffButton",
    "PinOnButton",
    "PlateId",
    "RingOnPlate",
    "RingTouchesWire",
    "SimEvent",
    "WrongKind",
]
