"""The six-button box law (foot interface 2, A3.1): each held button moves the tool at a constant speed.

Why its own law: the button box is the comparison interface of the study. It has no zero region and no
proportional control: a held button means "move along this axis at the chosen speed level", chosen
before the trial (SPEC §2). It drives 3 dof (x, y, z); ωz is always 0.

The mask is the BUTTONS frame's (SPEC §5): bit0 forward (+y), bit1 backward (−y), bit2 left (−x),
bit3 right (+x), bit4 up (+z), bit5 down (−z). Opposite buttons held together cancel on that axis; two
axes held together move diagonally (each axis at the level speed, as two real buttons would).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

FORWARD, BACKWARD, LEFT, RIGHT, UP, DOWN = (1 << i for i in range(6))
BUTTON_BITS = 0x3F
"""Bits 6 and 7 are not buttons (reserved by the protocol) and are ignored."""

# (bit, axis, sign): the SPEC §5 bit order and the SPEC §3 axes.
_BUTTONS: tuple[tuple[int, int, float], ...] = (
    (FORWARD, 1, +1.0),
    (BACKWARD, 1, -1.0),
    (LEFT, 0, -1.0),
    (RIGHT, 0, +1.0),
    (UP, 2, +1.0),
    (DOWN, 2, -1.0),
)


@dataclass(frozen=True, slots=True)
class ButtonLawConfig:
    """Speed levels of the button box; the experimenter picks one before a trial (SPEC §2)."""

    levels_mm_s: tuple[float, ...] = (10.0, 25.0, 50.0)
    """Constant tool speed per held button (mm/s): slow for the 12 mm buttons and the wire, fast for
    travel; the top level equals the pedal laws' saturation so the interfaces are comparable."""
    default_level: int = 1

    def __post_init__(self) -> None:
        if not self.levels_mm_s or any(not (np.isfinite(v) and v > 0) for v in self.levels_mm_s):
            raise ValueError(f"levels_mm_s must be positive speeds, got {self.levels_mm_s}")
        if not 0 <= self.default_level < len(self.levels_mm_s):
            raise ValueError(f"default_level {self.default_level} out of range 0..{len(self.levels_mm_s) - 1}")


class ButtonLaw:
    """Held-button mask -> (vx, vy, vz, ωz=0) at the selected speed level."""

    kind = "buttons"

    def __init__(self, config: ButtonLawConfig | None = None, *, level: int | None = None) -> None:
        self.config = config or ButtonLawConfig()
        self._level = self.config.default_level
        if level is not None:
            self.level = level

    @property
    def level(self) -> int:
        return self._level

    @level.setter
    def level(self, level: int) -> None:
        if not 0 <= level < len(self.config.levels_mm_s):
            raise ValueError(f"speed level {level} out of range 0..{len(self.config.levels_mm_s) - 1}")
        self._level = level

    @property
    def speed_mm_s(self) -> float:
        return self.config.levels_mm_s[self._level]

    def command(self, mask: int) -> NDArray[np.float64]:
        """Velocity (mm/s ×3, rad/s) for the held buttons in ``mask`` (0..255)."""
        _check_mask(mask)
        v = np.zeros(4)
        for bit, axis, sign in _BUTTONS:
            if mask & bit:
                v[axis] += sign * self.speed_mm_s
        return v

    def is_neutral(self, mask: int) -> bool:
        """No button held (safety waits for this after a stop)."""
        _check_mask(mask)
        return mask & BUTTON_BITS == 0


def _check_mask(mask: int) -> None:
    if not isinstance(mask, (int, np.integer)) or isinstance(mask, bool) or not 0 <= mask <= 0xFF:
        raise ValueError(f"button mask must be an int in 0..255, got {mask!r}")
