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

import numpy as np
import pybullet as p

from app.sim.boards import PegBoard
from app.sim.events import (
    PinHitWrong,
    PinOffButton,
    PinOnButton,
    SimEvent,
)
from app.sim.irb120 import PinTool
from app.sim.kinematics import ContactConfig
from app.sim.scene import FLANGE_LINK, PegBoardBody
from app.sim.wire_contacts import ContactResult, WireContacts

logger = logging.getLogger(__name__)

# A tool standing on a bottomed cap, placed there by an IK solve, is within this of the travel's end.
_ROUND_OFF_MM = 1e-3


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
            if d >= self._travel - _ROUND_OFF_MM:
                normals.append(np.array([0.0, 0.0, 1.0]))  # the cap has bottomed out
        for i in sorted(self._on - on_now):
            events.append(PinOffButton(button_id=i))
        self._on = on_now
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
