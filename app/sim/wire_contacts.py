"""The wire task's contacts, ring against wire and end plates: pure numpy, no pybullet.

Apart from `app.sim.contacts` (whose peg board needs pybullet's closest points) because two arms use it:
the simulated arm (`ArmSim`) and the arm over EGM (`app.control.egm_arm`), which finds the ring's end
plates from the measured pose while the wire circuit itself is the task board's (SPEC §5). The method is
`app.sim.contacts`' docstring's: the ring's tube centre circle against the resampled wire centreline,
exact in closed form; plates are boxes against points on the ring circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.sim.boards import Box, WireBoard
from app.sim.events import RingOnPlate, RingTouchesWire, SimEvent
from app.sim.irb120 import RingTool
from app.sim.kinematics import ContactConfig


@dataclass(frozen=True, slots=True)
class ContactResult:
    """One tick: the events for scoring and the outward normals the arm must not move against."""

    events: tuple[SimEvent, ...] = ()
    blocking_normals: tuple[np.ndarray, ...] = ()


def point_box_distances(points: np.ndarray, box: Box) -> np.ndarray:
    """Euclidean distance from each point to an axis-aligned box (0 inside)."""
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    d = np.maximum(np.maximum(lo - points, 0.0), points - hi)
    return np.linalg.norm(d, axis=1)


def ring_points(T_world_tcp: np.ndarray, ring: RingTool, n: int) -> np.ndarray:
    """Points on the ring's tube centre circle: centre = TCP, in the tool's y-z plane (axis = tool x)."""
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    y, z = T_world_tcp[:3, 1], T_world_tcp[:3, 2]
    return T_world_tcp[:3, 3] + ring.centre_radius_mm * (np.cos(a)[:, None] * y + np.sin(a)[:, None] * z)


@dataclass(slots=True)
class _WireState:
    wire: bool = False
    plates: dict[str, bool] = field(default_factory=lambda: {"a": False, "b": False})


class WireContacts:
    """Ring vs wire and end plates, in numpy (no pybullet body needed).

    The wire centreline polyline is resampled every ``wire_step_mm``; each sample's distance to the ring's
    tube centre circle is exact (closed form), so the only error is the sampling: for a 0.25 mm step and
    distances near the 2.25 mm contact threshold it is below 0.005 mm (deep overlaps are coarser, but are
    touches either way).
    """

    def __init__(self, *, board: WireBoard, ring: RingTool, config: ContactConfig, wire_step_mm: float = 0.25) -> None:
        self._board, self._ring, self._cfg = board, ring, config
        pts = board.points_mm
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        si = np.linspace(0.0, s[-1], max(2, int(math.ceil(s[-1] / wire_step_mm)) + 1))
        self._wire = np.column_stack([np.interp(si, s, pts[:, k]) for k in range(3)])
        # Paths are z(x) (x increasing), so the samples near the ring are one slice found by bisection.
        self._x_sorted = bool(np.all(np.diff(self._wire[:, 0]) > 0))
        self._reach = ring.centre_radius_mm + ring.tube_diameter_mm / 2 + board.wire_diameter_mm / 2 + config.query_distance_mm
        self._r_wire = board.wire_diameter_mm / 2
        self._r_tube = ring.tube_diameter_mm / 2
        self._state = _WireState()

    def reset(self) -> None:
        self._state = _WireState()

    def wire_gap_mm(self, T_world_tcp: np.ndarray) -> tuple[float, np.ndarray]:
        """Surface gap between ring tube and wire (negative = overlap) and the unit normal from wire to ring."""
        c, axis = T_world_tcp[:3, 3], T_world_tcp[:3, 0]
        R = self._ring.centre_radius_mm
        wire = self._wire
        if self._x_sorted:
            cx = float(c[0])
            lo, hi = np.searchsorted(wire[:, 0], (cx - self._reach, cx + self._reach))
            if hi <= lo:
                return math.inf, np.zeros(3)
            wire = wire[lo:hi]
        d = wire - c
        h = d @ axis
        radial = d - h[:, None] * axis
        rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        dist = np.sqrt(h * h + (rho - R) ** 2)  # point to circle, exact
        k = int(np.argmin(dist))
        gap = float(dist[k]) - self._r_tube - self._r_wire
        if rho[k] > 1e-9:
            on_circle = c + R * radial[k] / rho[k]
        else:  # wire point on the ring axis: every circle point is equally near; push along the axis
            on_circle = c + R * T_world_tcp[:3, 1]
        normal = on_circle - wire[k]
        norm = float(np.linalg.norm(normal))
        return gap, (normal / norm if norm > 0 else np.zeros(3))

    def update(self, T_world_tcp: np.ndarray) -> ContactResult:
        cfg, st = self._cfg, self._state
        events: list[SimEvent] = []
        normals: list[np.ndarray] = []
        gap, n = self.wire_gap_mm(T_world_tcp)
        touching = gap <= (cfg.release_mm if st.wire else cfg.touch_mm)
        if gap <= cfg.touch_mm:
            normals.append(n)
        if touching != st.wire:
            events.append(RingTouchesWire(touching=touching))
            st.wire = touching
        pts = None
        for plate in self._board.plates:
            box = plate.box
            c = T_world_tcp[:3, 3]
            # Cheap reject: ring centre farther from the plate than the ring's reach.
            if point_box_distances(c[None, :], box)[0] > self._ring.centre_radius_mm + self._r_tube + cfg.query_distance_mm:
                on = False
            else:
                pts = ring_points(T_world_tcp, self._ring, cfg.ring_samples) if pts is None else pts
                dist = point_box_distances(pts, box)
                gap_p = float(dist.min()) - self._r_tube
                on = gap_p <= (cfg.release_mm if st.plates[plate.name] else cfg.touch_mm)
                if gap_p <= cfg.touch_mm:
                    # Plates are perpendicular to x: push back along x, away from the plate.
                    centre_x = 0.5 * (box.lo[0] + box.hi[0])
                    normals.append(np.array([math.copysign(1.0, c[0] - centre_x), 0.0, 0.0]))
            if on != st.plates[plate.name]:
                events.append(RingOnPlate(plate=plate.name, touching=on))
                st.plates[plate.name] = on
        return ContactResult(tuple(events), tuple(normals))


