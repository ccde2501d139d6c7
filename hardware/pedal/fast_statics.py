"""The statics mapping for one sample on the control tick: the exact model's numbers at a fraction of its cost.

Why: `command_from_tared` is vectorised numpy (Levenberg-Marquardt forward kinematics, then the springs'
resultant); for one sample it costs 120-400 µs in numpy call overheads, most of a 1 ms tick. This is the
same model in scalar Python for one sample: implied lengths (Hooke, clamped to [solid, slack]), slack
guides left out of the fit when three or more remain, Gauss-Newton on the six lengths from the
linearised inverse at home (within 1.4 mm of the answer over the workspace, so two steps reach a
micrometre) or, on the tick, from the previous sample's pose (a millisecond away: one step), then minus the springs' resultant at that pose and Fz from the pitch cells. It keeps the
exact model in both modes (elastic and isometric), not a linearisation; when Gauss-Newton does not
settle (a degenerate reading) it falls back to `command_from_tared`.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np

from .geometry import DEFAULT_GEOMETRY, PedalGeometry
from .kinematics import _guide_table, _home_pinv, _state
from .statics import MM_PER_M, command_from_tared

logger = logging.getLogger(__name__)

__all__ = ["StaticsFastPath", "fast_statics"]

SETTLED_MM = 0.002  # a Gauss-Newton step this small leaves the pose within a micrometre (elastic: quadratic)
MAX_STEPS = 12


class StaticsFastPath:
    """`fast(tared8) -> (Fx, Fy, Fz, M)` for one sample of tared cells, the statics model of `command_from_tared`."""

    def __init__(self, geom: PedalGeometry = DEFAULT_GEOMETRY) -> None:
        self.geom = geom
        self._pts = _guide_table(geom)
        self._pinv = [[float(v) for v in row] for row in _home_pinv(geom)]
        self._l0 = float(geom.home_length_mm)
        self._f0 = float(geom.preload_n)
        self._k = float(geom.spring_rate_n_per_mm)
        self._solid = float(geom.solid_length_mm)
        self._slack = float(geom.slack_length_mm)
        self._longest = min(self._slack, float(geom.extension_stop_mm))  # at the stop the length is known
        self.fallbacks = 0
        self._last: list[float] | None = None  # the last sample's pose: the next one starts from it

    def __call__(self, tared8: np.ndarray | list[float]) -> np.ndarray:
        t = tared8.tolist() if isinstance(tared8, np.ndarray) else list(tared8)
        out = self._planar(t)
        if out is None:
            self.fallbacks += 1
            return np.asarray(command_from_tared(np.asarray(t, float), self.geom), float)
        fx, fy, m = out
        return np.array([fx, fy, t[6] - t[7], m])

    def _planar(self, t: list[float]) -> tuple[float, float, float] | None:
        l0, f0, k, solid, slack = self._l0, self._f0, self._k, self._solid, self._slack
        forces = [f0 + t[i] for i in range(6)]
        longest = self._longest
        lengths = [min(max(l0 - t[i] / k, solid), longest) for i in range(6)]
        w = [1.0 if length < slack else 0.0 for length in lengths]
        if sum(w) < 3:
            w = [1.0] * 6
        q = self._last
        if q is None:
            dl = [length - l0 for length in lengths]
            q = [sum(row[i] * dl[i] for i in range(6)) for row in self._pinv]
        for _ in range(MAX_STEPS):
            st = _state(q, self._pts)
            a00 = a01 = a02 = a11 = a12 = a22 = g0 = g1 = g2 = 0.0
            for (length, ux, uy, arm, _), wi, target in zip(st, w, lengths, strict=True):
                if not wi:
                    continue
                r = length - target
                a00 += ux * ux
                a01 += ux * uy
                a02 += ux * arm
                a11 += uy * uy
                a12 += uy * arm
                a22 += arm * arm
                g0 += ux * r
                g1 += uy * r
                g2 += arm * r
            # Cramer's rule on the 3x3 normal equations A dq = -g
            c00 = a11 * a22 - a12 * a12
            c01 = a02 * a12 - a01 * a22
            c02 = a01 * a12 - a02 * a11
            det = a00 * c00 + a01 * c01 + a02 * c02
            if not det > 1e-12:
                return None
            c11 = a00 * a22 - a02 * a02
            c12 = a01 * a02 - a00 * a12
            c22 = a00 * a11 - a01 * a01
            dx = -(c00 * g0 + c01 * g1 + c02 * g2) / det
            dy = -(c01 * g0 + c11 * g1 + c12 * g2) / det
            dphi = -(c02 * g0 + c12 * g1 + c22 * g2) / det
            q = [q[0] + dx, q[1] + dy, q[2] + dphi]
            if math.hypot(dx, dy) + abs(dphi) * 150.0 < SETTLED_MM:  # yaw weighed by a typical lever (mm)
                break
        else:
            self._last = None
            return None
        self._last = q
        st = _state(q, self._pts)
        fx = fy = mz = 0.0
        for (_, ux, uy, arm, _), f in zip(st, forces, strict=True):
            fx += f * ux
            fy += f * uy
            mz += f * arm
        return -fx, -fy, -mz / MM_PER_M


@lru_cache(maxsize=16)
def fast_statics(geom: PedalGeometry = DEFAULT_GEOMETRY) -> StaticsFastPath:
    """The fast path of a geometry (one per geometry: it holds only tables)."""
    return StaticsFastPath(geom)
