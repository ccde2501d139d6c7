"""Builds the pybullet bodies of the robot and the peg board inside one client.

Why a module: the scene is the only place that knows pybullet body and link indices; contact
classification (app.sim.contacts) gets back a small map from link index to what the link is.

Units: the pybullet world is in **millimetres** (the robot URDF is loaded with ``globalScaling=1000``).
Bullet rounds convex shapes by a collision margin of 0.001 scene units; in metres that is 1 mm and
distorts a 2 mm pin by half its radius, in millimetres it is 1 µm.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import pybullet as p

from app.sim.boards import PegBoard
from app.sim.irb120 import N_JOINTS, ToolName, urdf_path

logger = logging.getLogger(__name__)

PYBULLET_SCALE = 1000.0  # URDF metres -> scene millimetres
FLANGE_LINK = N_JOINTS  # link index of "flange" (carries the tool shapes) in the generated URDF
TCP_LINK = N_JOINTS + 1

LinkKind = Literal["board", "peg", "button"]


@dataclass(frozen=True, slots=True)
class BoardLink:
    """What a link of the peg board body is: its kind and the peg it belongs to (-1 for the plate)."""

    kind: LinkKind
    peg_id: int

    @property
    def name(self) -> str:
        return "board" if self.kind == "board" else f"{self.kind}{self.peg_id}"


@dataclass(frozen=True, slots=True)
class PegBoardBody:
    body_id: int
    links: dict[int, BoardLink]  # pybullet link index (-1 = base plate) -> what it is


def load_robot(client: int, tool: ToolName, *, base_orientation_xyzw: tuple[float, float, float, float]) -> int:
    """Load the IRB120 variant carrying ``tool`` with a fixed base at the world origin.

    The scene frame is the world frame (SPEC §3 axes); the robot's DH base is rotated into it.
    """
    return p.loadURDF(
        str(urdf_path(tool)),
        basePosition=[0.0, 0.0, 0.0],
        baseOrientation=list(base_orientation_xyzw),
        useFixedBase=True,
        globalScaling=PYBULLET_SCALE,
        flags=p.URDF_IGNORE_VISUAL_SHAPES,  # DIRECT mode renders nothing; viser reads the URDF itself
        physicsClientId=client,
    )


def build_peg_board(client: int, board: PegBoard) -> PegBoardBody:
    """One multibody: the board plate as the base, each peg and its button cap as fixed links.

    One body means one ``getClosestPoints`` call per tick covers the whole board (world frame, mm).
    """
    spec = board.spec
    sx, sy, th = spec.plate_size_mm
    plate = p.createCollisionShape(p.GEOM_BOX, halfExtents=[sx / 2, sy / 2, th / 2], physicsClientId=client)
    shapes, positions, links = [], [], {-1: BoardLink("board", -1)}
    cx, cy = spec.centre_mm
    for peg in board.pegs:
        shapes.append(
            p.createCollisionShape(p.GEOM_CYLINDER, radius=spec.peg_diameter_mm / 2, height=peg.height_mm, physicsClientId=client)
        )
        positions.append([peg.x_mm - cx, peg.y_mm - cy, th / 2 + peg.height_mm / 2])
        links[len(shapes) - 1] = BoardLink("peg", peg.peg_id)
    for peg in board.pegs:
        shapes.append(
            p.createCollisionShape(
                p.GEOM_CYLINDER, radius=spec.button_diameter_mm / 2, height=spec.button_height_mm, physicsClientId=client
            )
        )
        positions.append([peg.x_mm - cx, peg.y_mm - cy, th / 2 + peg.height_mm + spec.button_height_mm / 2])
        links[len(shapes) - 1] = BoardLink("button", peg.peg_id)
    n = len(shapes)
    body = p.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=plate,
        basePosition=[cx, cy, spec.top_z_mm - th / 2],
        baseOrientation=[0, 0, 0, 1],
        linkMasses=[0] * n,
        linkCollisionShapeIndices=shapes,
        linkVisualShapeIndices=[-1] * n,
        linkPositions=positions,
        linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=[0] * n,
        linkJointTypes=[p.JOINT_FIXED] * n,
        linkJointAxis=[[0, 0, 1]] * n,
        physicsClientId=client,
    )
    logger.debug("peg board body %d with %d links (arrangement %d)", body, n, board.arrangement_index)
    return PegBoardBody(body, links)
