"""Peg and wire task scoring (report A3.4.1, A3.4.2) as pure state machines fed with contact events.

The control loop stamps each :mod:`app.sim.events` event with ``time.monotonic_ns()`` and feeds it to a
:class:`PegScoring` or :class:`WireScoring`; neither reads a clock, so they are tested and replayed exactly.
"""

from __future__ import annotations

from app.tasks.peg import PegResult, PegScoring, PegScoringConfig, Press, PressCriterion, WrongHit
from app.tasks.wire import Collision, WireResult, WireScoring, WireScoringConfig

__all__ = [
    "Collision",
    "PegResult",
    "PegScoring",
    "PegScoringConfig",
    "Press",
    "PressCriterion",
    "WireResult",
    "WireScoring",
    "WireScoringConfig",
    "WrongHit",
]
