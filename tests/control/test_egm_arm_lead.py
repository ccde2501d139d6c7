"""The EGM arm's commanded pose never runs far ahead of the measured one (issue 21: a real bench's safety).

An arm that something stopped (a solid, a collision stop, a slow controller) reports the same joints
while the foot keeps pushing; the station must not integrate the push into a target that would carry the
arm on with a jerk once it is free. The controller side is a plain UDP socket in the test, sending
EgmRobot messages with fixed joints and reading the station's EgmSensor answers."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from app.control.egm_arm import EgmArm, EgmArmConfig
from app.sim.kinematics import ArmConfig
from hardware.arm.egm import decode_sensor, encode_robot

pytestmark = pytest.mark.integration

CYCLE_S = 0.004  # SPEC §2


def test_a_stopped_arm_is_not_pushed_on_further_than_the_lead_bound() -> None:
    cfg = EgmArmConfig(port=0, host="127.0.0.1", controller="127.0.0.1", max_lead_mm=3.0)
    arm = EgmArm(ArmConfig(), cfg)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(5.0)
    try:
        q_stuck = arm._ctl.solve_ik(np.array([0.0, 400.0, 60.0]), 0.0)  # the arm stands here, whatever it is told
        measured = arm._ctl.world_fk(q_stuck)[0][:3, 3].copy()

        def cycle(seqno: int, cmd: list[float]) -> tuple[np.ndarray, bool]:
            robot.sendto(encode_robot(seqno=seqno, tm_ms=4 * seqno, joints_rad=q_stuck), ("127.0.0.1", arm.port))
            assert arm.wait(5.0) is not None
            state = arm.step(cmd, CYCLE_S)
            target = decode_sensor(robot.recv(65536)).joints_rad
            return arm._ctl.world_fk(np.asarray(target))[0][:3, 3], state.blocked

        leads, blocked = [], []
        for k in range(1, 201):  # 0.8 s pushing down at 50 mm/s: 40 mm of command into a stopped arm
            tcp, b = cycle(k, [0.0, 0.0, -50.0, 0.0])
            leads.append(float(np.linalg.norm(tcp - measured)))
            blocked.append(b)
        step_mm = 50.0 * CYCLE_S
        assert max(leads) <= cfg.max_lead_mm + step_mm + 1e-6
        assert leads[-1] >= cfg.max_lead_mm - step_mm  # it did push up to the bound
        assert not blocked[0] and blocked[-1]
        # sideways the push goes on, but the lead stays bounded
        for k in range(201, 301):
            tcp, b = cycle(k, [50.0, 0.0, -50.0, 0.0])
            assert float(np.linalg.norm(tcp - measured)) <= cfg.max_lead_mm + 2 * step_mm + 1e-6
        # the foot lets go: the model is put back on the measured arm at once
        tcp, b = cycle(301, [0.0, 0.0, 0.0, 0.0])
        tcp, b = cycle(302, [0.0, 0.0, 0.0, 0.0])
        assert float(np.linalg.norm(tcp - measured)) < 1e-6 and not b
    finally:
        robot.close()
        arm.close()


def test_the_lead_bound_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_lead_mm"):
        EgmArmConfig(max_lead_mm=0.0)
