"""Mechanics and calibration of the compliant pedal (report Ch. 3, SPEC §4-§5), numpy only.

`geometry` holds the numbers, `kinematics` maps poses and guide lengths, `statics` maps cell forces to
the foot's command wrench and a foot wrench to the rest pose and cell readings, and `calibration`
converts ADC counts to newtons and tares on the host.
"""

from __future__ import annotations

from .calibration import Calibration, CalibrationError, Tare
from .geometry import DEFAULT_GEOMETRY, PedalGeometry
from .kinematics import (
    forward_kinematics,
    guide_jacobian,
    guide_lengths,
    in_workspace,
    translation_range,
    yaw_range,
)
from .statics import (
    Equilibrium,
    EquilibriumError,
    FootWrench,
    command_from_tared,
    command_matrix,
    command_wrench,
    equilibrium,
    implied_lengths,
    pitch_cells,
    resultant,
    spring_forces,
)

__all__ = [
    "DEFAULT_GEOMETRY",
    "Calibration",
    "CalibrationError",
    "Equilibrium",
    "EquilibriumError",
    "FootWrench",
    "PedalGeometry",
    "Tare",
    "command_from_tared",
    "command_matrix",
    "command_wrench",
    "equilibrium",
    "forward_kinematics",
    "guide_jacobian",
    "guide_lengths",
    "implied_lengths",
    "in_workspace",
    "pitch_cells",
    "resultant",
    "spring_forces",
    "translation_range",
    "yaw_range",
]
