"""A subject's mapping fitted and scored as the report did: held-out data, at a stated sample rate.

Why this module: the accuracy the station stores is what the study reports, so it must be measured the way
the report measured it (4.2, Fig. 30): a model fitted on some movements and scored on others, at 50 Hz.
Scoring a model on the very samples it was fitted on says nothing (its min-max zero bands are taken from
those samples, so every off-axis value of them falls inside a band: ~100 % by construction), and fitting on
every sample of a 1 kHz capture widens min-max bands with twenty times the samples the report had.

- **Rate.** Each capture (subject, direction, repetition) is decimated on its own from its recorded rate to
  ``rate_hz`` by the nearest integer factor, through scipy's polyphase anti-alias FIR
  (``scipy.signal.resample_poly``, Kaiser window; the ends padded by a fitted line, not zeros). No filter
  spans two movements. The full-rate capture stays as recorded: only the fit and the score see the copy.
  ``rate_hz=None`` keeps the recorded rate.
- **Held out.** Leave-one-repetition-out over the single-direction captures: for each repetition r, fit on
  the other repetitions (plus the rest capture, which sets the rest point and the zero bands and is never
  scored) and score repetition r. The three folds' counts (P_c, P_t) are summed per direction: the report
  pools the repetitions of a direction the same way (accuracy.py).
- **Diagonal test.** When diagonal captures exist, the model fitted on every single-direction repetition
  (the one the station then uses) is scored on them: Table 6's test set, never used to fit.
- **Training.** That model on its own training data: kept, but only under this name.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.signal import resample_poly

from app.mapping.accuracy import AccuracyTable
from app.mapping.directions import DIAGONAL_DIRECTIONS, REST, SINGLE_DIRECTIONS
from app.mapping.fit import FitConfig, FitError, evaluate_mapping, fit_mapping
from app.mapping.model import KNN_METHODS, FittedMapping, Method
from app.mapping.recordings import Recording

logger = logging.getLogger(__name__)

EvaluationKind = Literal["held_out", "diagonal_test", "training"]
EVALUATION_KINDS: tuple[EvaluationKind, ...] = ("held_out", "diagonal_test", "training")

REPORT_RATE_HZ = 50.0
"""The report's sample rate of the calibration data (SPEC §1, Ch. 3): its bands and accuracies are at it."""


def recorded_rate_hz(t: np.ndarray) -> float:
    """Mean sample rate of one capture's time stamps (s); NaN with fewer than two distinct times."""
    t = np.asarray(t, dtype=float)
    span = float(t[-1] - t[0]) if t.size >= 2 else 0.0
    return (t.size - 1) / span if span > 0 else math.nan


def decimate_recording(rec: Recording, *, rate_hz: float | None) -> tuple[Recording, float | None]:
    """Each capture of `rec` brought down to `rate_hz` (anti-aliased); returns it and the recorded rate.

    The factor is the nearest integer to recorded/target (the pedal streams at a fixed 1 kHz, so 20 for the
    report's 50 Hz); a capture already at or below the target is kept as it is. The recorded rate returned
    is the median over captures.
    """
    if rate_hz is not None and not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, not {rate_hz}")
    rates = [recorded_rate_hz(rec.t[rows]) for _, rows in rec.trials()]
    finite = [r for r in rates if math.isfinite(r)]
    source = float(np.median(finite)) if finite else None
    if rate_hz is None:
        return rec, source
    parts: list[Recording] = []
    for (_, _, _), rows in rec.trials():
        part = rec.select(rows)
        src = recorded_rate_hz(part.t)
        q = int(round(src / rate_hz)) if math.isfinite(src) else 1
        if q <= 1:
            parts.append(part)
            continue
        forces = resample_poly(part.forces, 1, q, axis=0, padtype="line")
        m = forces.shape[0]
        t = part.t[0] + np.arange(m) * (q / src)
        parts.append(Recording(np.full(m, part.subject[0]), np.full(m, part.direction[0]),
                               np.full(m, part.rep[0]), t, forces))
    return Recording.concat(parts), source


@dataclass
class SubjectEvaluation:
    """The model the station uses, with its accuracy tables by kind of evaluation."""

    model: FittedMapping
    """Fitted on every single-direction repetition (and rest) at ``rate_hz``."""
    rate_hz: float | None
    """The rate the model was fitted and scored at (None: the recorded rate)."""
    recorded_rate_hz: float | None
    tables: dict[EvaluationKind, AccuracyTable] = field(default_factory=dict)
    folds: int = 0
    """Leave-one-repetition-out folds behind the held-out table (0: none could be made)."""
    notes: list[str] = field(default_factory=list)
    """Why a kind of evaluation is missing, in words for the console."""

    def total(self, kind: EvaluationKind) -> float | None:
        table = self.tables.get(kind)
        if table is None:
            return None
        value = table.total()
        return None if math.isnan(value) else value


def _pool(tables: list[AccuracyTable]) -> AccuracyTable:
    directions = [d for d in SINGLE_DIRECTIONS if any(d in t.directions for t in tables)]
    subjects = list(dict.fromkeys(s for t in tables for s in t.subjects))
    pooled = AccuracyTable(directions, subjects)
    for t in tables:
        for key, (pc, pt) in t.counts.items():
            old = pooled.counts.get(key, (0, 0))
            pooled.counts[key] = (old[0] + pc, old[1] + pt)
        pooled.trial_counts.update(t.trial_counts)
    return pooled


def evaluate_subject(rec: Recording, method: Method, *, config: FitConfig | None = None,
                     rate_hz: float | None = REPORT_RATE_HZ) -> SubjectEvaluation:
    """Fit `method` on a subject's captures (tared N, any rate) and score it held out; see the docstring.

    Raises :class:`~app.mapping.fit.FitError` when the model itself cannot be fitted; a held-out fold that
    cannot be fitted (a direction captured once only) leaves the held-out table out, with a note.
    """
    cfg = config or FitConfig()
    data, source = decimate_recording(rec, rate_hz=rate_hz)
    singles = data.only([*SINGLE_DIRECTIONS, REST])
    model = fit_mapping(singles, method, config=cfg)
    model.training = {**model.training, "rate_hz": rate_hz, "recorded_rate_hz": source}
    out = SubjectEvaluation(model=model, rate_hz=rate_hz, recorded_rate_hz=source)
    scored = data.only(list(SINGLE_DIRECTIONS))
    out.tables["training"] = evaluate_mapping(model, scored, include=[d for d in SINGLE_DIRECTIONS
                                                                      if d in set(scored.direction.tolist())])
    reps = sorted(set(scored.rep.tolist()))
    if len(reps) < 2:
        out.notes.append(f"one repetition per direction ({reps or 'none'}): no held-out accuracy; "
                         "leave-one-repetition-out needs at least two")
    else:
        folds: list[AccuracyTable] = []
        try:
            for r in reps:
                train = singles.select((singles.direction == REST) | (singles.rep != r))
                test = scored.select(scored.rep == r)
                fold = fit_mapping(train, method, config=cfg)
                folds.append(evaluate_mapping(fold, test, include=[d for d in SINGLE_DIRECTIONS
                                                                   if d in set(test.direction.tolist())]))
        except FitError as exc:
            out.notes.append(f"held-out fold without repetition {r} cannot be fitted ({exc}): "
                             "no held-out accuracy")
        else:
            out.tables["held_out"] = _pool(folds)
            out.folds = len(folds)
    diagonals = data.only(list(DIAGONAL_DIRECTIONS))
    if method in KNN_METHODS:
        # kNN's classes are the single directions (Table A4 is single-only): a diagonal is never its answer.
        out.notes.append("kNN classifies the single directions only: no diagonal test")
    elif len(diagonals):
        present = set(diagonals.direction.tolist())
        out.tables["diagonal_test"] = evaluate_mapping(model, diagonals,
                                                       include=[d for d in DIAGONAL_DIRECTIONS if d in present])
    else:
        out.notes.append("no diagonal captures: no diagonal test")
    logger.info("%s at %s Hz (recorded %s Hz): %s", method, rate_hz, source,
                {k: out.total(k) for k in out.tables})
    return out
