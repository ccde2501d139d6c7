"""The virtual controller as the arm (`STATION_ARM=virtual`, `python -m app demo --arm virtual`, issue 21).

Here nothing of the simulation runs in the control loop: the virtual controller is a process of its own
that speaks EGM like an IRC5 (a message every 4 ms by its clock), owns pybullet's IRB120 and the board, and
opens the task boards' Mega as a pty. The loop answers its messages, and the A3 scoring reads the board's
`BOARD` frames (presses, the wire circuit) and the controller's wrong hits from its scene socket. The
assertions come from A3.4 and the geometry of the boards, not from an earlier output. Whole trials on it,
scored from the board, are `tests/app/test_demo.py`'s (the demo's default arm).
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from app.control.egm_arm import VirtualScene
from app.sim.boards import load_peg_board, load_tools
from app.sim.controller_process import VirtualControllerProcess
from app.sim.events import PinHitWrong
from app.sim.kinematics import ArmConfig, DLSController
from hardware.arm.egm import EgmSensorLink

pytestmark = pytest.mark.slow


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_pin_driven_into_a_peg_is_a_wrong_hit_from_the_controllers_scene(tmp_path: Path) -> None:
    """No board signals a peg's side: the simulation finds it and says so on the scene socket."""
    port = _free_udp_port()
    vc = VirtualControllerProcess(station_port=port, run_dir=tmp_path / "run")
    link = EgmSensorLink(port=port, host="127.0.0.1")
    vc.start()
    scene = VirtualScene(vc.control_path, vc.scene_path)
    try:
        board = load_peg_board().board(0)
        assert scene.command({"tool": "pin"})["tool"] == "pin"
        scene.command({"board": "peg", "arrangement": 0})
        # the tip 2 mm into the side of the tallest peg, 10 mm below its cap: no way in but through it
        peg = max(board.pegs, key=lambda p: p.height_mm)
        body_r = board.spec.peg_diameter_mm / 2
        inside = np.array([peg.x_mm + body_r - 2.0, peg.y_mm, peg.button_top_z_mm - board.spec.button_height_mm - 10.0])
        ctl = DLSController(ArmConfig(), load_tools().T_flange_tcp("pin"))
        goal = ctl.solve_ik(inside, 0.0)
        hits: list[PinHitWrong] = []
        deadline = time.monotonic() + 30.0
        while not hits and time.monotonic() < deadline:
            state = link.receive(timeout_s=0.5)
            if state is not None:
                link.answer(state, goal)  # the link's limits make it a walk at the SPEC §2 speeds
            hits += [ev for ev in scene.events() if isinstance(ev, PinHitWrong)]
        assert hits, "the controller reported no wrong hit with the pin inside a peg"
        assert hits[0].kind in ("peg_side", "board") and hits[0].body
    finally:
        scene.close()
        link.close()
        vc.stop()
