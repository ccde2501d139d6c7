"""IRB120 model: DH kinematics (SPEC §2) against pybullet loading the generated URDF."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from app.sim.irb120 import (
    DH_ROWS,
    JOINT_LOWER_RAD,
    JOINT_SPEED_RAD_S,
    JOINT_UPPER_RAD,
    ToolSet,
    fk_and_jacobian,
    forward_kinematics,
    joint_frames,
    urdf_path,
    urdf_text,
)
from app.sim.scene import FLANGE_LINK, PYBULLET_SCALE, TCP_LINK

SPEC_LOWER_DEG = [-165, -110, -110, -160, -120, -400]
SPEC_UPPER_DEG = [165, 110, 70, 160, 120, 400]
SPEC_SPEED_DEG_S = [250, 250, 250, 320, 320, 420]


def test_dh_table_is_spec() -> None:
    rows = [(r.a_mm, math.degrees(r.alpha_rad), r.d_mm, math.degrees(r.theta_offset_rad)) for r in DH_ROWS]
    spec = [(0, -90, 290, 0), (270, 0, 0, -90), (70, -90, 0, 0), (0, 90, 302, 0), (0, -90, 0, 0), (0, 0, 72, 180)]
    np.testing.assert_allclose(np.array(rows), np.array(spec, dtype=float), atol=1e-12)
    assert np.degrees(JOINT_LOWER_RAD) == pytest.approx(SPEC_LOWER_DEG)
    assert np.degrees(JOINT_UPPER_RAD) == pytest.approx(SPEC_UPPER_DEG)
    assert np.degrees(JOINT_SPEED_RAD_S) == pytest.approx(SPEC_SPEED_DEG_S)


def test_zero_pose_flange_at_spec_point() -> None:
    T = forward_kinematics(np.zeros(6))
    assert T[:3, 3] == pytest.approx([374.0, 0.0, 630.0], abs=1e-9)
    # In the zero pose the wrist points straight forward: flange z along base +x.
    assert T[:3, 2] == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)


def test_fast_fk_and_jacobian_match_reference_and_finite_differences(tools: ToolSet) -> None:
    rng = np.random.default_rng(7)
    T_ft = tools.T_flange_tcp("pin")
    for _ in range(20):
        q = rng.uniform(JOINT_LOWER_RAD, JOINT_UPPER_RAD)
        T, J = fk_and_jacobian(q, T_ft)
        np.testing.assert_allclose(T, joint_frames(q)[-1] @ T_ft, atol=1e-9)
        h = 1e-6
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Tp, Tm = forward_kinematics(q + dq, T_ft), forward_kinematics(q - dq, T_ft)
            np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-4)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T[:3, :3].T  # = [omega]x
            np.testing.assert_allclose(J[3:, i], [dR[2, 1], dR[0, 2], dR[1, 0]], atol=1e-6)


@pytest.mark.parametrize("tool", ["none", "pin", "ring"])
def test_pybullet_fk_matches_dh_over_random_configurations(tool: str, tools: ToolSet) -> None:
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf_path(tool)), useFixedBase=True, globalScaling=PYBULLET_SCALE, physicsClientId=client)
        assert p.getNumJoints(robot, physicsClientId=client) == 8
        for j in range(6):
            info = p.getJointInfo(robot, j, physicsClientId=client)
            assert info[8] == pytest.approx(JOINT_LOWER_RAD[j]) and info[9] == pytest.approx(JOINT_UPPER_RAD[j])
            assert info[11] == pytest.approx(JOINT_SPEED_RAD_S[j])
        rng = np.random.default_rng(3)
        for q in [np.zeros(6), *rng.uniform(JOINT_LOWER_RAD, JOINT_UPPER_RAD, size=(40, 6))]:
            p.resetJointStatesMultiDof(robot, list(range(6)), [[v] for v in q], physicsClientId=client)
            for link, T_ft in ((FLANGE_LINK, None), (TCP_LINK, tools.T_flange_tcp(tool))):  # type: ignore[arg-type]
                ls = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=client)
                T = forward_kinematics(q, T_ft)
                assert np.asarray(ls[4]) == pytest.approx(T[:3, 3], abs=1e-3)  # float32 inside Bullet
                R = np.asarray(p.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
                np.testing.assert_allclose(R, T[:3, :3], atol=1e-5)
        # The zero pose in the scene: flange at SPEC (374, 0, 630) mm.
        p.resetJointStatesMultiDof(robot, list(range(6)), [[0.0]] * 6, physicsClientId=client)
        ls = p.getLinkState(robot, FLANGE_LINK, computeForwardKinematics=True, physicsClientId=client)
        assert ls[4] == pytest.approx((374.0, 0.0, 630.0), abs=1e-3)
    finally:
        p.disconnect(physicsClientId=client)


@pytest.mark.parametrize("tool", ["none", "pin", "ring"])
def test_committed_urdfs_are_generated_from_the_table(tool: str, tools: ToolSet) -> None:
    assert urdf_path(tool).read_text() == urdf_text(tool, tools)  # type: ignore[arg-type]


def test_tool_offsets(tools: ToolSet) -> None:
    assert tools.T_flange_tcp("pin")[2, 3] == tools.pin.length_mm
    assert tools.T_flange_tcp("ring")[2, 3] == tools.ring.stem_length_mm
    assert tools.ring.inner_diameter_mm == 14.0  # SPEC §7
