"""A3.2 dominant-leg decision as one pure function with a named rule for every outcome.

Why explicit: A3.2 says the kick test decides, the self-report "acts as a reference", and when they
differ a backup test (step forward or one-leg balance) is run that "has the same weight" as the kick
test. Two tests of equal weight can split; the report does not say what then. Our rule, recorded with
each result so the export can show how every leg was decided:

* kick majority == self-report -> that leg (``kicks_agree``); no backup.
* they differ, no backup yet -> ``leg=None``, ``needs_backup=True`` (``backup_required``).
* backup == kick majority -> the kick leg (``backup_confirms_kicks``): both tests agree, the reference
  is outvoted.
* backup == self-report (so the two equal-weight tests split 1:1) -> the self-report leg
  (``tie_broken_by_self_report``): with the tests level, the reference A3.2 names is the only evidence
  left to break the tie.

A backup given when none is needed is ignored (the rule stays ``kicks_agree``). The kick count must be
odd (the definition enforces 3), so the kick test always has a majority.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

Leg = Literal["left", "right"]
DominantLegRule = Literal[
    "kicks_agree", "backup_required", "backup_confirms_kicks", "tie_broken_by_self_report"
]
_LEGS = ("left", "right")


@dataclass(frozen=True, slots=True)
class DominantLegResult:
    leg: Leg | None  # None while the backup test is still needed
    needs_backup: bool
    rule: DominantLegRule
    kick_majority: Leg
    kicks_for_majority: int  # how many kicks went to the majority leg (e.g. 2 of 3)


def _check_leg(value: object, what: str) -> None:
    if value not in _LEGS:
        raise ValueError(f"{what} must be 'left' or 'right', got {value!r}")


def kick_majority(kicks: Sequence[Leg]) -> tuple[Leg, int]:
    """The leg that kicked most often and how often; needs an odd number of kicks."""
    if not kicks:
        raise ValueError("at least one kick is needed")
    if len(kicks) % 2 == 0:
        raise ValueError(f"an odd number of kicks is needed for a majority, got {len(kicks)}")
    for k, leg in enumerate(kicks):
        _check_leg(leg, f"kick {k + 1}")
    n_left = sum(1 for leg in kicks if leg == "left")
    n_right = len(kicks) - n_left
    return ("left", n_left) if n_left > n_right else ("right", n_right)


def dominant_leg(kicks: Sequence[Leg], self_report: Leg, backup: Leg | None = None) -> DominantLegResult:
    """Decide the dominant leg from the kick test, the self-report and (if needed) the backup test."""
    majority, n = kick_majority(kicks)
    _check_leg(self_report, "self_report")
    if backup is not None:
        _check_leg(backup, "backup")
    if self_report == majority:
        return DominantLegResult(majority, False, "kicks_agree", majority, n)
    if backup is None:
        return DominantLegResult(None, True, "backup_required", majority, n)
    if backup == majority:
        return DominantLegResult(majority, True, "backup_confirms_kicks", majority, n)
    return DominantLegResult(self_report, True, "tie_broken_by_self_report", majority, n)
