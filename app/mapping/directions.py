"""Direction names and their sign patterns (report Table 4, 5 and 6; SPEC §3).

Every other mapping module speaks in these names, so the criterion of Tables 5 and 6 lives in exactly
one place: a direction is a pattern of -1/0/+1 over the four command signals (Fx, Fy, Fz, M).
"""

from __future__ import annotations

import numpy as np

SIGNALS: tuple[str, ...] = ("Fx", "Fy", "Fz", "M")
"""The four command signals, in this order everywhere (columns of every command array)."""

CELLS: tuple[str, ...] = tuple(f"F{i}" for i in range(1, 9))

REST = "REST"

# Table 4: one pole of one signal per single direction.
_SINGLE_POLES: dict[str, tuple[int, int]] = {
    "L": (0, -1),
    "R": (0, +1),
    "F": (1, +1),
    "B": (1, -1),
    "TU": (2, +1),
    "TD": (2, -1),
    "S": (3, +1),
    "P": (3, -1),
}

SINGLE_DIRECTIONS: tuple[str, ...] = ("L", "R", "F", "B", "TU", "TD", "S", "P")
"""Table 5 order (i = 1..8)."""

DIAGONAL_DIRECTIONS: tuple[str, ...] = (
    "LF", "RF", "LB", "RB", "LTU", "RTU", "LTD", "RTD", "FTU", "BTU", "FTD", "BTD",
)
"""Table 6 order (i = 1..12); each is the union of two single poles."""

_DIAGONAL_PARTS: dict[str, tuple[str, str]] = {
    "LF": ("L", "F"), "RF": ("R", "F"), "LB": ("L", "B"), "RB": ("R", "B"),
    "LTU": ("L", "TU"), "RTU": ("R", "TU"), "LTD": ("L", "TD"), "RTD": ("R", "TD"),
    "FTU": ("F", "TU"), "BTU": ("B", "TU"), "FTD": ("F", "TD"), "BTD": ("B", "TD"),
}

ALL_DIRECTIONS: tuple[str, ...] = (REST, *SINGLE_DIRECTIONS, *DIAGONAL_DIRECTIONS)


def _build_patterns() -> dict[str, tuple[int, int, int, int]]:
    patterns: dict[str, tuple[int, int, int, int]] = {REST: (0, 0, 0, 0)}
    for name, (axis, sign) in _SINGLE_POLES.items():
        p = [0, 0, 0, 0]
        p[axis] = sign
        patterns[name] = (p[0], p[1], p[2], p[3])
    for name, parts in _DIAGONAL_PARTS.items():
        p = [0, 0, 0, 0]
        for part in parts:
            axis, sign = _SINGLE_POLES[part]
            p[axis] = sign
        patterns[name] = (p[0], p[1], p[2], p[3])
    return patterns


PATTERNS: dict[str, tuple[int, int, int, int]] = _build_patterns()
"""Direction -> sign of (Fx, Fy, Fz, M) that a correct command vector has (0 means must be zero)."""


def pattern(direction: str) -> np.ndarray:
    """The sign pattern of `direction` as an int array of 4 (raises KeyError for unknown names)."""
    return np.asarray(PATTERNS[direction], dtype=np.int8)


def pattern_matrix(directions: tuple[str, ...] | list[str]) -> np.ndarray:
    """Stack of patterns, shape (len(directions), 4)."""
    return np.asarray([PATTERNS[d] for d in directions], dtype=np.int8)


def involves(direction: str, signal_index: int) -> bool:
    """Whether moving in `direction` is meant to drive that signal (non-zero in its pattern)."""
    return PATTERNS[direction][signal_index] != 0


def is_single(direction: str) -> bool:
    return direction in _SINGLE_POLES


def is_diagonal(direction: str) -> bool:
    return direction in _DIAGONAL_PARTS
