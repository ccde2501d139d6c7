"""Contact detection for the two tasks, turned into the typed events of app.sim.events.

Why here and not in scoring: what counts as "on a button", "a peg side" or "touching the wire" is
geometry; the scoring machines only see events. Each tick also yields blocking normals: the arm is
position-controlled with no dynamics, so without them the tool would pass through pegs and wire.

- Peg task: one ``getClosestPoints`` call between the tool link and the board multibody (plate, pegs and
  button caps as links) answers every wrong-area contact; the button press is decided in numpy from the
  tip position (tip centre inside the 12 mm disc, at or below the cap top), exact and cheap.
- Wire task: pure numpy. The ring is its tube centre circle, the wire its centreline polyline finely
  resampled; the distance from each wire sample to the circle is exact in closed form, and touching
  means min distance <= ring tube radius + wire radius (error < 0.005 mm). A Bullet capsule chain and a
  sphere torus would instead add shape margins and a bumpy torus surface on a 5.75 mm clearance. Plates
  are boxes: point-to-box distance against points sampled on the ring circle.

Hysteresis (``release_mm``) keeps a tool resting on a surface from chattering between touch and release.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from app.sim.boards import Box, PegBoard, WireBoard
from app.sim.events import (
    PinHitWrong,
    PinOffButton,
    PinOnButton,
    RingOnPlate,
    RingTouchesWire,
    SimEvent,
)
from app.sim.irb120 import PinTool, RingTool
from app.sim.kinematics import ContactConfig
from app.sim.scene import FLANGE_LINK, PegBoardBody

logger = logging.getLogger(__name__)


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


class PegContacts:
    """Pin vs peg board. The board body must already be in the client (app.sim.scene.build_peg_board)."""

    def __init__(self, *, client: int, robot_id: int, board: PegBoard, body: PegBoardBody, pin: PinTool,
                 config: ContactConfig) -> None:
        self._client, self._robot, self._board, self._body = client, robot_id, board, body
        self._pin, self._cfg = pin, config
        spec = board.spec
        # Plain floats: five pegs per tick are cheaper in Python than through numpy's per-call overhead.
        self._buttons = [(pg.peg_id, pg.x_mm, pg.y_mm, pg.button_top_z_mm) for pg in board.pegs]
        self._r_button = spec.button_diameter_mm / 2
        self._travel = spec.button_travel_mm
        self._k = spec.button_stiffness_n_per_mm
        self._on: set[int] = set()
        self._wrong: set[str] = set()

    @property
    def body_id(self) -> int:
        """The pybullet body of the board this detector queries."""
        return self._body.body_id

    def reset(self) -> None:
        self._on.clear()
        self._wrong.clear()

    def update(self, T_world_tcp: np.ndarray) -> ContactResult:
        cfg = self._cfg
        tip = T_world_tcp[:3, 3]
        events: list[SimEvent] = []
        normals: list[np.ndarray] = []
        # Buttons: tip centre inside the disc, at/below the cap top (release above + release_mm).
        tx, ty, tz = float(tip[0]), float(tip[1]), float(tip[2])
        r2 = self._r_button * self._r_button
        on_now: set[int] = set()
        depth: dict[int, float] = {}
        for i, bx, by, top in self._buttons:
            if (tx - bx) ** 2 + (ty - by) ** 2 > r2:
                continue
            d = top - tz
            limit = -cfg.release_mm if i in self._on else -(cfg.touch_mm + cfg.settle_mm)
            if limit <= d <= self._travel + 1.0:
                on_now.add(i)
                depth[i] = d
        # Wrong areas, from pybullet: tool link vs all board links in one call.
        touching: set[str] = set()
        cps = p.getClosestPoints(
            self._robot, self._body.body_id, cfg.query_distance_mm, linkIndexA=FLANGE_LINK, physicsClientId=self._client
        )
        for cp in cps:
            dist, link = cp[8], self._body.links.get(cp[4])
            if link is None:
                continue
            limit = cfg.release_mm if link.name in self._wrong else cfg.touch_mm
            n = np.asarray(cp[7], dtype=float)
            if link.kind == "button":
                if link.peg_id in on_now:
                    continue  # the press itself
                if dist <= cfg.touch_mm:
                    normals.append(n)
                if abs(n[2]) >= cfg.side_normal_max_z:
                    continue  # resting on the cap's rim from above: touching the button, not the peg
                name = f"peg{link.peg_id}"
            else:
                name = link.name
            if dist <= limit:
                touching.add(name)
                if dist <= cfg.touch_mm and link.kind != "button":
                    normals.append(n)
        for name in sorted(touching - self._wrong):
            events.append(PinHitWrong(kind="board" if name == "board" else "peg_side", body=name))
        self._wrong = touching
        for i in sorted(on_now):
            d = max(0.0, depth[i])
            events.append(PinOnButton(button_id=i, depth_mm=d, force_proxy=self._k * d))
            if d >= self._travel:
                normals.append(np.array([0.0, 0.0, 1.0]))  # the cap has bottomed out
        for i in sorted(self._on - on_now):
            events.append(PinOffButton(button_id=i))
        self._on = on_now
        return ContactResult(tuple(events), tuple(normals))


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


class ContactTracker:
    """The active task's contact detector; ``update`` is called once per control tick by ArmSim."""

    def __init__(self) -> None:
        self._active: PegContacts | WireContacts | None = None

    def set(self, detector: PegContacts | WireContacts | None) -> None:
        self._active = detector

    @property
    def detector(self) -> PegContacts | WireContacts | None:
        return self._active

    def reset(self) -> None:
        if self._active is not None:
            self._active.reset()

    def update(self, T_world_tcp: np.ndarray) -> ContactResult:
        if self._active is None:
            return ContactResult()
        return self._active.update(T_world_tcp)
