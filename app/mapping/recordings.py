"""Labelled recordings: the CSV format every mapping command reads and writes.

A recording is one row per sample, `subject,direction,rep,t,F1..F8` (t in seconds, forces in tared
newtons: zero at the pedal's rest reading). Files may come from other tools, so columns are found by
name (any order, extra columns ignored) and every defect is reported with the file, the line number and
the column, never as a traceback.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.mapping.directions import ALL_DIRECTIONS, CELLS, SIGNALS

logger = logging.getLogger(__name__)

KEY_COLUMNS: tuple[str, ...] = ("subject", "direction", "rep", "t")
RECORDING_COLUMNS: tuple[str, ...] = (*KEY_COLUMNS, *CELLS)
COMMAND_COLUMNS: tuple[str, ...] = (*KEY_COLUMNS, *SIGNALS)


class RecordingError(ValueError):
    """A malformed recording; `str()` names the file, the line and the column."""

    def __init__(self, path: str | Path, message: str, *, row: int | None = None,
                 column: str | None = None) -> None:
        self.path = str(path)
        self.row = row
        self.column = column
        where = self.path
        if row is not None:
            where += f": row {row}"
        if column is not None:
            where += f", column {column!r}" if row is not None else f": column {column!r}"
        super().__init__(f"{where}: {message}")


@dataclass
class Recording:
    """Samples with their labels; arrays are aligned row by row."""

    subject: np.ndarray  # (N,) str
    direction: np.ndarray  # (N,) str
    rep: np.ndarray  # (N,) int
    t: np.ndarray  # (N,) float, s
    forces: np.ndarray  # (N, 8) float, tared N

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def select(self, mask: np.ndarray) -> Recording:
        return Recording(self.subject[mask], self.direction[mask], self.rep[mask], self.t[mask],
                         self.forces[mask])

    def only(self, directions: tuple[str, ...] | list[str]) -> Recording:
        """The rows whose direction is one of `directions`."""
        return self.select(np.isin(self.direction, list(directions)))

    def directions(self) -> list[str]:
        """Directions present, in the canonical order of ALL_DIRECTIONS."""
        present = set(self.direction.tolist())
        return [d for d in ALL_DIRECTIONS if d in present]

    def trials(self) -> Iterator[tuple[tuple[str, str, int], np.ndarray]]:
        """(subject, direction, rep) -> row indices, in order of first appearance."""
        groups: dict[tuple[str, str, int], list[int]] = {}
        for i, key in enumerate(zip(self.subject.tolist(), self.direction.tolist(), self.rep.tolist(),
                                    strict=True)):
            groups.setdefault(key, []).append(i)
        for key, rows in groups.items():
            yield key, np.asarray(rows, dtype=np.intp)

    @staticmethod
    def concat(parts: list[Recording]) -> Recording:
        return Recording(
            np.concatenate([p.subject for p in parts]),
            np.concatenate([p.direction for p in parts]),
            np.concatenate([p.rep for p in parts]),
            np.concatenate([p.t for p in parts]),
            np.concatenate([p.forces for p in parts], axis=0),
        )


def _number(text: str, path: Path, row: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RecordingError(path, f"{text!r} is not a number", row=row, column=column) from None
    if not math.isfinite(value):
        raise RecordingError(path, f"{text!r} is not a finite number", row=row, column=column)
    return value


def read_recording(path: str | Path) -> Recording:
    """Read a labelled recording; raises RecordingError naming file, row (1 = header) and column."""
    path = Path(path)
    try:
        handle = path.open(newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise RecordingError(path, f"cannot open: {exc.strerror}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise RecordingError(path, "file is empty (expected a header "
                                 f"{','.join(RECORDING_COLUMNS)})") from None
        except csv.Error as exc:
            raise RecordingError(path, f"not a CSV file ({exc})", row=1) from None
        names = [h.strip() for h in header]
        index: dict[str, int] = {}
        for col in RECORDING_COLUMNS:
            if col not in names:
                raise RecordingError(path, "missing column (header needs "
                                     f"{','.join(RECORDING_COLUMNS)})", row=1, column=col)
            index[col] = names.index(col)
        width = max(index.values()) + 1
        subjects: list[str] = []
        directions: list[str] = []
        reps: list[int] = []
        times: list[float] = []
        forces: list[list[float]] = []
        valid = set(ALL_DIRECTIONS)
        line = 1
        try:
            for line, fields in enumerate(reader, start=2):
                if not fields or all(not f.strip() for f in fields):
                    continue  # blank lines are harmless
                if len(fields) < width:
                    missing = next(c for c in RECORDING_COLUMNS if index[c] >= len(fields))
                    raise RecordingError(path, f"row has {len(fields)} fields, expected {len(names)}",
                                         row=line, column=missing)
                subject = fields[index["subject"]].strip()
                if not subject:
                    raise RecordingError(path, "empty subject", row=line, column="subject")
                direction = fields[index["direction"]].strip().upper()
                if direction not in valid:
                    raise RecordingError(
                        path, f"unknown direction {fields[index['direction']]!r} (one of "
                        f"{', '.join(ALL_DIRECTIONS)})", row=line, column="direction")
                rep_text = fields[index["rep"]].strip()
                rep = _number(rep_text, path, line, "rep")
                if rep != int(rep):
                    raise RecordingError(path, f"{rep_text!r} is not an integer", row=line, column="rep")
                subjects.append(subject)
                directions.append(direction)
                reps.append(int(rep))
                times.append(_number(fields[index["t"]], path, line, "t"))
                forces.append([_number(fields[index[c]], path, line, c) for c in CELLS])
        except csv.Error as exc:
            raise RecordingError(path, f"CSV syntax error ({exc})", row=line) from None
    if not times:
        raise RecordingError(path, "no data rows after the header")
    logger.debug("read %d rows from %s", len(times), path)
    return Recording(
        np.asarray(subjects, dtype=object).astype(str),
        np.asarray(directions).astype(str),
        np.asarray(reps, dtype=np.int64),
        np.asarray(times, dtype=float),
        np.asarray(forces, dtype=float).reshape(-1, 8),
    )


def _fmt(value: float) -> str:
    return format(float(value), ".9g")


def write_recording(path: str | Path, rec: Recording) -> None:
    """Write `rec` as `subject,direction,rep,t,F1..F8` (tared N, s)."""
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(RECORDING_COLUMNS)
        for i in range(len(rec)):
            writer.writerow([rec.subject[i], rec.direction[i], int(rec.rep[i]), _fmt(rec.t[i]),
                             *(_fmt(v) for v in rec.forces[i])])


def write_commands(path: str | Path, rec: Recording, commands: np.ndarray) -> None:
    """Write one command per row: `subject,direction,rep,t,Fx,Fy,Fz,M`."""
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(COMMAND_COLUMNS)
        for i in range(len(rec)):
            writer.writerow([rec.subject[i], rec.direction[i], int(rec.rep[i]), _fmt(rec.t[i]),
                             *(_fmt(v) for v in commands[i])])


def activity(forces: np.ndarray) -> np.ndarray:
    """How hard the foot is pushing: the norm of the 8 tared cells (N), row by row."""
    return np.linalg.norm(np.asarray(forces, dtype=float), axis=-1)


def phase_mask(rec: Recording, *, fraction: float) -> np.ndarray:
    """Rows of non-rest trials whose activity is at least `fraction` of their trial's peak.

    With fraction ~0.7 this picks the holds of the ramp-hold-release movements (A3.3); with ~0.1 it
    picks everything but the idle start and end. The peak is the trial's 98th percentile of activity,
    so one spike does not move it. REST rows are never in the mask.
    """
    mask = np.zeros(len(rec), dtype=bool)
    act = activity(rec.forces)
    for (_, direction, _), rows in rec.trials():
        if direction == "REST" or rows.size == 0:
            continue
        peak = float(np.percentile(act[rows], 98.0))
        if peak <= 0.0:
            continue
        mask[rows] = act[rows] >= fraction * peak
    return mask
