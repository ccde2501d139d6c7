"""The plan view's static scene (GET /api/teleop/plan): what the console's 2D view draws besides the
snapshots, as JSON, from the same boards and DH rows the simulation uses. Pure: no server."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.sim.boards import load_peg_board, load_wire_boards
from app.sim.irb120 import forward_kinematics
from app.sim.kinematics import ArmConfig
from app.transforms import rot_z
from app.viz.plan import plan_scene


@pytest.fixture(scope="module")
def scene() -> dict:
    out = plan_scene(arm=ArmConfig(), peg_spec=load_peg_board(), wire_boards=load_wire_boards())
    return json.loads(json.dumps(out))  # what the page gets: JSON values only


def _dh(row: list[float], q: float) -> np.ndarray:
    a, alpha, d, offset = row
    th = offset + q
    return np.array([[math.cos(th), -math.sin(th) * math.cos(alpha), math.sin(th) * math.sin(alpha), a * math.cos(th)],
                     [math.sin(th), math.cos(th) * math.cos(alpha), -math.cos(th) * math.sin(alpha), a * math.sin(th)],
                     [0.0, math.sin(alpha), math.cos(alpha), d],
                     [0.0, 0.0, 0.0, 1.0]])


def test_the_scene_carries_the_spec_dh_rows_and_they_give_the_sims_flange(scene) -> None:
    rows = scene["arm"]["dh"]
    # SPEC §2: (a mm, alpha, d mm, theta offset)
    assert [(a, round(math.degrees(al)), d, round(math.degrees(off))) for a, al, d, off in rows] == [
        (0.0, -90, 290.0, 0), (270.0, 0, 0.0, -90), (70.0, -90, 0.0, 0), (0.0, 90, 302.0, 0),
        (0.0, -90, 0.0, 0), (0.0, 0, 72.0, 180)]
    yaw = scene["arm"]["base_yaw_rad"]
    assert yaw == ArmConfig().base_yaw_rad
    rng = np.random.default_rng(5)
    for _ in range(5):  # the page's product of the rows, turned by the base yaw, is the sim's flange in the world
        q = rng.uniform(-1.5, 1.5, 6)
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw)
        for row, qi in zip(rows, q, strict=True):
            T = T @ _dh(row, float(qi))
        assert T[:3, 3] == pytest.approx(rot_z(yaw) @ forward_kinematics(q)[:3, 3], abs=1e-9)


def test_every_arrangement_and_wire_path_is_there_with_its_geometry(scene) -> None:
    spec = load_peg_board()
    assert len(scene["peg"]) == len(spec.arrangements)
    for k, drawn in enumerate(scene["peg"]):
        board = spec.board(k)
        assert [(p["x_mm"], p["y_mm"]) for p in drawn["pegs"]] == [(p.x_mm, p.y_mm) for p in board.pegs]
        assert drawn["top_z_mm"] == board.spec.top_z_mm and len(drawn["pegs"]) == 5  # A3.4.1: five pegs
    wires = load_wire_boards()
    assert set(scene["wire"]) == set(wires)
    for name, drawn in scene["wire"].items():
        assert np.array(drawn["points_mm"]) == pytest.approx(np.asarray(wires[name].points_mm))
        assert len(drawn["plates_mm"]) == 2  # plate a, then plate b
    ws = ArmConfig().workspace
    assert scene["workspace"] == {"lo": list(ws.lo), "hi": list(ws.hi)}
