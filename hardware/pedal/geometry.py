"""The compliant pedal's geometry and spring data (SPEC §4, report 3.3 and 3.6-3.7) in one place.

Every number the mechanics model uses lives here as a field of `PedalGeometry`, so kinematics,
statics, the virtual pedal and the station's statics mapping all read the same values. The six
compression-spring guides form a 6-RPR planar parallel mechanism (x, y, yaw); the treadle's pitch axis
is separate, held level by two antagonistic torsion springs that bear on load cells F7 (toe side) and
F8 (heel side).

Units: millimetres, newtons, newtons per millimetre, radians, newton-metres for torques.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

logger = logging.getLogger(__name__)

Point = tuple[float, float]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PedalGeometry:
    """Geometry, springs and pitch axis of the compliant pedal; the defaults are SPEC §4."""

    # Pedal attachment points B_1..B_6 in the pedal frame {C} (mm), SPEC §4 table: back, front,
    # front-left, front-right, back-left, back-right. Guides 1-2 lie along y, guides 3-6 along x.
    pedal_points_mm: tuple[Point, ...] = (
        (0.0, -150.0), (0.0, 150.0), (-60.0, 105.0), (60.0, 105.0), (-60.0, -105.0), (60.0, -105.0),
    )
    # Base points A_1..A_6 in the base frame {O} (mm), SPEC §4 table. The springs sit outside the
    # mobile frame (3.3.2) so home is the single minimum of elastic energy.
    base_points_mm: tuple[Point, ...] = (
        (0.0, -270.0), (0.0, 270.0), (-180.0, 105.0), (180.0, 105.0), (-180.0, -105.0), (180.0, -105.0),
    )
    # Hinge-to-hinge guide length at home (SPEC §4): every guide is 120 mm with the pedal centred.
    home_length_mm: float = 120.0
    # Spring rate: 200 N/m (3.3.1, chosen by trial among 100..1000 N/m) = 0.2 N/mm.
    spring_rate_n_per_mm: float = 0.2
    # Spring free length (3.3.2): 6.0 cm.
    spring_free_length_mm: float = 60.0
    # Maximum deflection before the coils touch (3.3.2): 4.8 cm, so the solid spring is 12 mm long.
    spring_max_deflection_mm: float = 48.0
    # Deflection at home (3.3.2): 2.8 cm on every spring.
    home_deflection_mm: float = 28.0
    # Preload on every cell at home (3.3.2, SPEC §4): 5.6 N = 28 mm x 0.2 N/mm (checked below).
    preload_n: float = 5.6
    # Guide length when its spring is solid (SPEC §4): home 120 mm minus the 20 mm of travel left
    # (48 - 28). Shorter is impossible: the guide becomes a rigid strut (isometric mode).
    solid_length_mm: float = 100.0
    # Guide length at which the spring reaches its free length: 120 + 28 mm. Longer, the spring is
    # unloaded and the guide slack (force 0); nothing stops the pedal there.
    slack_length_mm: float = 148.0
    # End stop on every guide's extension (the guide rod's collar, in series with the spring and its
    # cell): Table 3 gives +-20 mm and +-12.5 degrees and Fig. 22 leaves no room to translate at the
    # maximum yaw, but with nothing stopping an extending guide the workspace keeps two thin lobes at
    # |y| ~ 20-35 mm up to 18.4 degrees of yaw. 145 mm is just past the 144.44 mm the diagonal guides
    # reach at the 12.45 degree pure-yaw limit, so the stop removes the lobes and changes nothing
    # else: a push within the isometric range at yaw ~ 0 extends no guide past 141.4 mm (the x-y
    # corner). Because the stop is in the guide, its pull passes through the cell like a solid strut's
    # push, so the cells still measure the whole foot wrench (3.7.2). math.inf: no stop.
    extension_stop_mm: float = 145.0
    # Pitch range set by the stop block (3.6, Table 3): +-10 degrees.
    pitch_stop_rad: float = math.radians(10.0)
    # --- Pitch axis: the report and SPEC give no numbers; these are the project's defaults. ---
    # Lever arm from the pitch axis to where each torsion-spring leg bears on its cell (F7 toe side,
    # F8 heel side). 100 mm is about half of a sole length either side of an axis under the arch.
    # Fz = dF7 - dF8 is then the pitch torque divided by this arm, a force "moved to the centre" (3.7.2).
    pitch_lever_mm: float = 100.0
    # Total torsional stiffness of the spring pair about the pitch axis. Chosen so that the 10 degree
    # stop is reached at 2.5 N*m of foot torque (25 N at the 100 mm arm): a moderate ankle effort,
    # in the same range as the translational springs (9.6 - 5.6 = 4 N of travel force per guide).
    pitch_stiffness_nm_per_rad: float = 2.5 / math.radians(10.0)
    # Preload of each torsion spring's cell with the treadle level (the pair is balanced, 3.3.2).
    # It must be at least the cell change at the stop (2.5 N*m / 2 / 0.1 m = 12.5 N) so the relieved
    # cell never goes slack inside the pitch range; 15 N leaves a margin and stays well inside the
    # 0-60 N span of the amplified LW1025-25 channels.
    pitch_preload_n: float = 15.0
    # Tolerance for the consistency checks of the redundant SPEC numbers (mm and N).
    consistency_tol: float = field(default=1e-6, repr=False)

    def __post_init__(self) -> None:
        if len(self.pedal_points_mm) != 6 or len(self.base_points_mm) != 6:
            raise ValueError("PedalGeometry needs exactly 6 pedal points and 6 base points")
        k = self.spring_rate_n_per_mm
        if k <= 0:
            raise ValueError(f"spring rate must be positive, got {k} N/mm")
        tol = self.consistency_tol
        checks = {
            "preload_n (= spring rate x home deflection)": (self.preload_n, k * self.home_deflection_mm),
            "solid_length_mm (= home length - (max deflection - home deflection))": (
                self.solid_length_mm,
                self.home_length_mm - (self.spring_max_deflection_mm - self.home_deflection_mm),
            ),
            "slack_length_mm (= home length + home deflection)": (
                self.slack_length_mm, self.home_length_mm + self.home_deflection_mm,
            ),
        }
        for name, (given, derived) in checks.items():
            if abs(given - derived) > tol:
                raise ValueError(f"inconsistent pedal geometry: {name} is {given}, the springs give {derived}")
        if not self.extension_stop_mm > self.home_length_mm:
            raise ValueError(
                f"extension stop {self.extension_stop_mm} mm must be longer than the home length "
                f"{self.home_length_mm} mm"
            )
        if not 0 < self.home_deflection_mm < self.spring_max_deflection_mm < self.spring_free_length_mm:
            raise ValueError("need 0 < home deflection < max deflection < spring free length")
        home = np.linalg.norm(self.b_mm - self.a_mm, axis=1)
        if np.max(np.abs(home - self.home_length_mm)) > 1e-6:
            raise ValueError(
                f"guide lengths at home are {home.round(6).tolist()} mm, not {self.home_length_mm} mm"
            )
        change_at_stop = self.pitch_torque_at_stop_nm / 2.0 / (self.pitch_lever_mm / 1000.0)
        if self.pitch_preload_n < change_at_stop:
            raise ValueError(
                f"pitch preload {self.pitch_preload_n} N is below the {change_at_stop:.3f} N change at the "
                "stop: the relieved torsion cell would go slack inside the pitch range"
            )

    # Derived values: cached arrays (read-only) so hot loops do not rebuild them.
    @cached_property
    def a_mm(self) -> np.ndarray:
        """Base points A_i in {O}, shape (6, 2)."""
        return _readonly(np.asarray(self.base_points_mm, dtype=float))

    @cached_property
    def b_mm(self) -> np.ndarray:
        """Pedal points B_i in {C}, shape (6, 2)."""
        return _readonly(np.asarray(self.pedal_points_mm, dtype=float))

    @property
    def solid_force_n(self) -> float:
        """Spring force when the spring goes solid (9.6 N by default)."""
        return self.preload_n + self.spring_rate_n_per_mm * (self.home_length_mm - self.solid_length_mm)

    @property
    def pitch_torque_at_stop_nm(self) -> float:
        """Foot pitch torque at which the treadle reaches its stop."""
        return self.pitch_stiffness_nm_per_rad * self.pitch_stop_rad

    @cached_property
    def rest_forces_n(self) -> np.ndarray:
        """The 8 cell readings at rest (F1..F6 preload, F7/F8 torsion preload), shape (8,)."""
        return _readonly(np.array([self.preload_n] * 6 + [self.pitch_preload_n] * 2, dtype=float))


DEFAULT_GEOMETRY = PedalGeometry()
