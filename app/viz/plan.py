"""The console's 2D plan view: the static scene it draws, as plain JSON.

On a machine that draws WebGL in software (no GPU, as on many lab PCs) the console shows a top and a side
view on a 2D canvas instead of the viser scene (docs/PAGES.md). The page draws the arm's links from a
snapshot's `q_rad` (`/ws/state`) with the DH rows given here, and the board the run names (peg arrangement
or wire path) from the boards given here: the same numbers the simulation and the 3D view use.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from app.sim.irb120 import DH_ROWS
from app.viz.scene import board_viz, wire_viz


def plan_scene(*, arm: Any, peg_spec: Any, wire_boards: dict[str, Any]) -> dict[str, Any]:
    """Arm (`ArmConfig`: DH rows, base yaw, TCP workspace), every peg arrangement of `peg_spec`, every wire
    path of `wire_boards`; world frame, mm and rad."""
    return {
        "arm": {"dh": [[r.a_mm, r.alpha_rad, r.d_mm, r.theta_offset_rad] for r in DH_ROWS],
                "base_yaw_rad": float(arm.base_yaw_rad)},
        "workspace": {"lo": list(arm.workspace.lo), "hi": list(arm.workspace.hi)},
        "peg": [_plain(board_viz(peg_spec.board(k))) for k in range(len(peg_spec.arrangements))],
        "wire": {name: _plain(wire_viz(board)) for name, board in wire_boards.items()},
    }


def _plain(value: object) -> Any:
    """A viz dataclass as JSON values: fields by name, arrays and tuples as lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value
