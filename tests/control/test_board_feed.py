"""A task board's frames fed to scoring on the loop (`Teleop._feed_board`), pure logic on a stepped clock.

The link dates the frames of one read from the device's own clock (hardware/link.py, back-dated from the
read by their t_us), so a press can come dated before the tick the scoring was last advanced to. Found
in a full run: the peg scoring raised "time went backwards" inside the tick, which e-stopped the arm and
interrupted the trial. Each edge is fed at its own time, never before what the scoring has already seen
nor after this tick.
"""

from __future__ import annotations

from collections import deque
from types import SimpleNamespace

from app.tasks.board_events import BoardEvents
from app.tasks.peg import PegScoring
from app.teleop import Teleop
from hardware import protocol
from hardware.link import TimedMessage

MS = 1_000_000


def _loop() -> SimpleNamespace:
    """The loop's board state as `Teleop` keeps it (what `_feed_board` reads and writes)."""
    events = BoardEvents()
    events.restart(protocol.Board(seq=0, t_us=0, pressed=0, leds=0, wire=0))
    return SimpleNamespace(_board_frames=deque(), _board_events=events)


def _frame(seq: int, pressed: int, t_ns: int) -> TimedMessage:
    return TimedMessage(protocol.Board(seq=seq, t_us=t_ns // 1000, pressed=pressed, leds=0, wire=0), t_ns)


def test_a_board_press_dated_before_the_last_tick_is_scored_at_the_scorings_own_time() -> None:
    loop, scoring = _loop(), PegScoring()
    scoring.start(MS)
    scoring.tick(5 * MS)  # the tick at 5 ms; the press below was read after it, dated 4.9 ms
    loop._board_frames.append(_frame(1, 0b00001, 4 * MS + 900_000))
    Teleop._feed_board(loop, scoring, (), 6 * MS)  # type: ignore[arg-type]  # the loop's board state alone
    loop._board_frames.append(_frame(2, 0, 60 * MS))
    Teleop._feed_board(loop, scoring, (), 70 * MS)  # type: ignore[arg-type]  # (as above)
    presses = scoring.result().presses
    assert [(p.button_id, p.t_ns) for p in presses] == [(0, 5 * MS)]


def test_board_edges_are_never_fed_after_the_tick_they_are_read_in() -> None:
    loop, scoring = _loop(), PegScoring()
    scoring.start(MS)
    loop._board_frames.append(_frame(1, 0b00010, 9 * MS))  # dated after the tick that reads it
    Teleop._feed_board(loop, scoring, (), 8 * MS)  # type: ignore[arg-type]  # (as above)
    loop._board_frames.append(_frame(2, 0, 90 * MS))
    Teleop._feed_board(loop, scoring, (), 100 * MS)  # type: ignore[arg-type]  # (as above)
    assert [(p.button_id, p.t_ns) for p in scoring.result().presses] == [(1, 8 * MS)]
