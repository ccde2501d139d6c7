"""Direction-prediction accuracy exactly as the report's 4.2 and Tables 5 and 6 (SPEC §6).

For subject j and direction i, Acc_ij = P_c / P_t: P_t counts the non-zero command vectors of that
subject's trials in direction i (after the zero regions), P_c those whose signs match the direction's
pattern (and are exactly zero where the pattern says 0). The three repetitions of a direction are pooled
(sums of P_c and P_t), which is the report's indexing by subject and direction. A direction with no
non-zero vector at all has an undefined accuracy (NaN), never 0 % or 100 %.

Spread: the report prints "93% ± 4%" without saying over what; its per-direction numbers give a
standard deviation over the eight direction means of 4.2 (ddof=1), so that is `std_over_directions`.
The spread over subjects is given too, as a sample standard deviation (ddof=1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.mapping.directions import ALL_DIRECTIONS, PATTERNS, REST


def count_trial(commands: np.ndarray, direction: str) -> tuple[int, int]:
    """(P_c, P_t) for one trial's commands (N, 4), already passed through the zero regions."""
    c = np.asarray(commands, dtype=float).reshape(-1, 4)
    nonzero = np.any(c != 0.0, axis=1)
    correct = np.all(np.sign(c) == np.asarray(PATTERNS[direction]), axis=1) & nonzero
    return int(correct.sum()), int(nonzero.sum())


def _ratio(pc: int, pt: int) -> float:
    return pc / pt if pt > 0 else math.nan


def _sample_std(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.std(finite, ddof=1)) if len(finite) >= 2 else math.nan


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


@dataclass
class AccuracyTable:
    """Counts and accuracies (fractions 0..1, NaN when undefined) per subject and direction."""

    directions: list[str]
    subjects: list[str]
    counts: dict[tuple[str, str], tuple[int, int]] = field(default_factory=dict)  # (subj, dir) -> (Pc, Pt)
    trial_counts: dict[tuple[str, str, int], tuple[int, int]] = field(default_factory=dict)

    def accuracy(self, subject: str, direction: str) -> float:
        pc, pt = self.counts.get((subject, direction), (0, 0))
        return _ratio(pc, pt)

    def direction_mean(self, direction: str) -> float:
        """Mean over subjects of Acc_ij (subjects where it is undefined are left out)."""
        return _mean([self.accuracy(s, direction) for s in self.subjects])

    def direction_std(self, direction: str) -> float:
        """Sample standard deviation (ddof=1) over subjects."""
        return _sample_std([self.accuracy(s, direction) for s in self.subjects])

    def subject_total(self, subject: str) -> float:
        """Mean over the directions of one subject."""
        return _mean([self.accuracy(subject, d) for d in self.directions])

    def total(self) -> float:
        """The report's total: mean over directions of the direction means."""
        return _mean([self.direction_mean(d) for d in self.directions])

    def std_over_subjects(self) -> float:
        return _sample_std([self.subject_total(s) for s in self.subjects])

    def std_over_directions(self) -> float:
        return _sample_std([self.direction_mean(d) for d in self.directions])

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if math.isnan(v) else v

        return {
            "directions": {
                d: {"mean": num(self.direction_mean(d)), "std_over_subjects": num(self.direction_std(d)),
                    "per_subject": {s: num(self.accuracy(s, d)) for s in self.subjects},
                    "counts": {s: list(self.counts.get((s, d), (0, 0))) for s in self.subjects}}
                for d in self.directions
            },
            "subject_totals": {s: num(self.subject_total(s)) for s in self.subjects},
            "total": num(self.total()),
            "std_over_subjects": num(self.std_over_subjects()),
            "std_over_directions": num(self.std_over_directions()),
            "notes": "accuracy as a fraction; null = undefined (no non-zero vector); std with ddof=1",
        }


def accuracy_table(commands: np.ndarray, subjects: np.ndarray, directions: np.ndarray, reps: np.ndarray, *,
                   include: list[str] | tuple[str, ...] | None = None) -> AccuracyTable:
    """Table 5/6 accuracy of `commands` (N, 4, after zero regions) labelled row by row.

    REST rows are not a direction of the tables and are left out; `include` restricts (and orders)
    the directions; by default every non-rest direction present, in the report's order.
    """
    commands = np.asarray(commands, dtype=float).reshape(-1, 4)
    subjects = np.asarray(subjects).astype(str)
    directions = np.asarray(directions).astype(str)
    reps = np.asarray(reps)
    present = set(directions.tolist())
    order = list(include) if include is not None else [d for d in ALL_DIRECTIONS if d in present and d != REST]
    subject_list = list(dict.fromkeys(subjects.tolist()))
    table = AccuracyTable(order, subject_list)
    wanted = set(order)
    keys: dict[tuple[str, str, int], list[int]] = {}
    for i, key in enumerate(zip(subjects.tolist(), directions.tolist(), reps.tolist(), strict=True)):
        if key[1] in wanted:
            keys.setdefault(key, []).append(i)
    for (s, d, r), rows in keys.items():
        pc, pt = count_trial(commands[rows], d)
        table.trial_counts[(s, d, int(r))] = (pc, pt)
        old = table.counts.get((s, d), (0, 0))
        table.counts[(s, d)] = (old[0] + pc, old[1] + pt)
    return table


COUPLED_LEAKS: dict[str, tuple[int, ...]] = {
    "L": (3,), "R": (3,), "S": (0,), "P": (0,), "F": (2,), "B": (2,),
}
"""The cross-talk the report blames on feet (4.3): lateral <-> torsion, forward/backward -> pitch."""


def crosstalk_ratio(commands: np.ndarray, directions: np.ndarray, hold: np.ndarray, *,
                    leaks: dict[str, tuple[int, ...]] | None = None) -> float:
    """Off-axis over on-axis RMS of the commands during the holds of single-direction trials.

    Unit-free: each signal is first divided by its own RMS over the holds of the directions that drive
    it, so N and N*m (and the different strengths per axis) weigh alike. 0 means no cross-talk. By
    default every signal a direction should leave at 0 is off-axis; `leaks` (direction -> signal
    indices, e.g. COUPLED_LEAKS) restricts the off-axis part to chosen pairs, and the directions to
    those listed.
    """
    from app.mapping.directions import SINGLE_DIRECTIONS

    c = np.asarray(commands, dtype=float).reshape(-1, 4)
    directions = np.asarray(directions).astype(str)
    hold = np.asarray(hold, dtype=bool)
    pats = np.asarray([PATTERNS.get(d, (0, 0, 0, 0)) for d in directions.tolist()], dtype=float)
    singles = hold & np.isin(directions, list(SINGLE_DIRECTIONS))
    if not singles.any():
        return math.nan
    scale = np.empty(4)
    for k in range(4):
        rows = singles & (pats[:, k] != 0)
        scale[k] = math.sqrt(float(np.mean(c[rows, k] ** 2))) if rows.any() else 1.0
    if leaks is not None:
        singles &= np.isin(directions, list(leaks))
    z = c[singles] / np.where(scale > 0, scale, 1.0)
    on_mask = pats[singles] != 0
    if leaks is None:
        off_mask = ~on_mask
    else:
        off_mask = np.zeros_like(on_mask)
        for i, d in enumerate(directions[singles].tolist()):
            off_mask[i, list(leaks[d])] = True
    on = float(np.sqrt(np.mean(z[on_mask] ** 2)))
    off = float(np.sqrt(np.mean(z[off_mask] ** 2)))
    return off / on if on > 0 else math.nan
