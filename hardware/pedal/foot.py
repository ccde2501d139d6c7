"""The foot strapped to the pedal: it holds the pedal's x and yaw, so a firm push does not buckle a guide.

Why: a wrench that does not move with the pedal makes a solid front or back guide a pinned column. Moving
B_2 sideways by s = x - 150 mm x yaw tilts the 100 mm strut by s / 100, so a strut force P pushes B_2
further sideways with P s / 100 mm: a negative stiffness -(P / 100 mm) v v^T on (x, yaw) with
v = (1, -150 mm). Against the guides' Kx = 0.707 N/mm and K_yaw = 3 040 N*mm/rad it buckles at
P_crit = 100 mm / (1/Kx + 150^2/K_yaw) ~ 11 N (12.6 N in the full model): the model snaps to a corner with
three guides solid (docs/PEDAL.md). The real pedal does not: the foot is strapped in the fixture (report
3.5) and held by the leg, and at the limit "x, y, angle, alpha_i, beta_i will not change" (3.7.2) while
the cells keep measuring the push. What holds the pedal is the foot, not the guides, so it is modelled
here, on the side of the wrench.

Model: the foot goes to the x and yaw its lateral force and moment would give the pedal alone
(`commanded_pose`, the pure-x and pure-yaw responses, held at the limits beyond them) and resists leaving
them with stiffnesses kx and k_yaw, so it applies Fx - kx (x - x_cmd) and M - k_yaw (yaw - yaw_cmd). Under
a pure lateral force or moment the pedal sits exactly at the commanded pose and the foot applies exactly
what it commands (past the limits too, so the isometric mode of Ch. 3 is unchanged); with a push the
foot's stiffness adds to the guides' and P_crit = 100 mm / (1/(Kx + kx) + 150^2/(K_yaw + k_yaw)).
`equilibrium(..., foot=...)` returns the wrench actually applied, which is what the cells measure.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .geometry import DEFAULT_GEOMETRY, PedalGeometry

if TYPE_CHECKING:
    from .statics import Equilibrium, FootWrench

logger = logging.getLogger(__name__)

__all__ = ["DEFAULT_FOOT", "StrappedFoot", "buckling_load_n"]

# The buckling mode: B_2 (or B_1) is 150 mm from the centre on a 100 mm solid strut.
_STRUT_MM = 100.0
_ARM_MM = 150.0
# The guides' own stiffness at home (SPEC: -0.71 N/mm in x, -0.053 N*m per degree in yaw; both
# include the preload's turning of the guides).
_GUIDES_X_STIFFNESS_N_PER_MM = 0.707
_GUIDES_YAW_STIFFNESS_NM_PER_RAD = 0.0528 * 180.0 / math.pi
# Design load for the default stiffnesses: the randomised range reaches 100 N of push; P_crit is
# put at twice that, a margin of 2 on the strut, with the sideways and the turning compliance of the
# mode, 1/(Kx + kx) and 150^2/(K_yaw + k_yaw), sharing it equally.
_DESIGN_BUCKLING_LOAD_N = 200.0
_SHARE_MM_PER_N = 0.5 * _STRUT_MM / _DESIGN_BUCKLING_LOAD_N  # each compliance: 0.25 mm/N


def buckling_load_n(lateral_stiffness_n_per_mm: float, yaw_stiffness_nm_per_rad: float) -> float:
    """Force (N) on a solid front/back guide at which it buckles: 100 mm / (1/Kx' + 150^2/K_yaw')."""
    kx = _GUIDES_X_STIFFNESS_N_PER_MM + lateral_stiffness_n_per_mm
    k_yaw = (_GUIDES_YAW_STIFFNESS_NM_PER_RAD + yaw_stiffness_nm_per_rad) * 1000.0  # N*mm/rad
    return _STRUT_MM / (1.0 / kx + _ARM_MM**2 / k_yaw)


@dataclass(frozen=True)
class StrappedFoot:
    """A foot strapped in the fixture (3.5) that holds the x and yaw its wrench commands.

    Defaults: kx = 1/0.25 - 0.707 = 3.29 N/mm and k_yaw = 150^2/0.25 N*mm/rad - 3.04 = 86.96 N*m/rad, so
    that P_crit = 200 N, twice the 100 N of the heaviest push the station must model. A strapped foot held
    by the leg is far stiffer than the guides' 0.7 N/mm and 3 N*m/rad (3.7.2: at the limit the pedal's
    pose does not change), which is all the model needs; the report gives no number, so these are derived
    from the load range, not measured. A lateral force off by 1 N moves the foot 0.3 mm; a moment off by
    0.1 N*m turns it 0.07 degrees. Zero for either gives a foot that does not hold that axis.
    """

    lateral_stiffness_n_per_mm: float = 1.0 / _SHARE_MM_PER_N - _GUIDES_X_STIFFNESS_N_PER_MM
    yaw_stiffness_nm_per_rad: float = _ARM_MM**2 / _SHARE_MM_PER_N / 1000.0 - _GUIDES_YAW_STIFFNESS_NM_PER_RAD

    def __post_init__(self) -> None:
        for name in ("lateral_stiffness_n_per_mm", "yaw_stiffness_nm_per_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"foot {name} must be finite and >= 0, got {value}")

    def commanded_pose(self, wrench: FootWrench, geom: PedalGeometry = DEFAULT_GEOMETRY) -> tuple[float, float]:
        """(x_mm, yaw_rad) the foot holds under `wrench` (the pose of `reference`)."""
        ref = self.reference(wrench, geom)
        return float(ref.pose[0]), float(ref.pose[2])

    def reference(
        self, wrench: FootWrench, geom: PedalGeometry = DEFAULT_GEOMETRY, *, guess: Equilibrium | None = None
    ) -> Equilibrium:
        """Where the pedal alone comes to rest under the foot's wrench with its forward/backward push held at
        the force that reaches the y limit: its x and yaw are the pose the foot holds.

        Past that limit "x, y, angle will not change" (3.7.2): the extra push goes straight into the solid
        guide, so the foot keeps the pose it had at the limit. Below it the pedal alone is stable (the strut
        carries no load) and the foot applies exactly the commanded wrench. `guess`: the previous reference
        (`Equilibrium.foot_reference`), a warm start.
        """
        from .statics import FootWrench, equilibrium  # statics imports this module's type only

        limit = _y_limit_force_n(geom)
        fy = min(max(float(wrench.fy_n), -limit), limit)
        return equilibrium(FootWrench(float(wrench.fx_n), fy, float(wrench.m_nm)), geom, guess=guess)

    @property
    def buckling_load_n(self) -> float:
        """P_crit (N) of a solid front/back guide with this foot holding the pedal."""
        return buckling_load_n(self.lateral_stiffness_n_per_mm, self.yaw_stiffness_nm_per_rad)


DEFAULT_FOOT = StrappedFoot()


@lru_cache(maxsize=8)
def _y_limit_force_n(geom: PedalGeometry) -> float:
    """Forward push (N) that brings the pedal alone to y = +20 mm where guide 2 goes solid (~4.5 N)."""
    from .kinematics import guide_lengths
    from .statics import resultant

    limit_y = geom.home_length_mm - geom.solid_length_mm  # 20 mm of travel along the guide
    pose = np.array([0.0, limit_y, 0.0])
    lengths = guide_lengths(pose, geom)
    forces = np.where(lengths <= geom.slack_length_mm,
                      geom.spring_rate_n_per_mm * (geom.slack_length_mm - lengths), 0.0)
    return float(-resultant(pose, forces, geom)[1])
