"""ArmSim: DLS tracking, SPEC §2 joint and speed limits, the workspace box, singularities, threading."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from app.sim.arm import ArmConfig, ArmSim, WrongThreadError
from app.sim.boards import Box, PegBoardSpec
from app.sim.events import PinHitWrong, PinOffButton, PinOnButton
from app.sim.irb120 import JOINT_LOWER_RAD, JOINT_SPEED_RAD_S, JOINT_UPPER_RAD, forward_kinematics

DT = 0.001  # SPEC §8: 1 kHz control tick


def test_home_pose_points_the_tool_down(pin_sim: ArmSim) -> None:
    T = pin_sim.T_world_tcp
    assert T[:3, 3] == pytest.approx(pin_sim.config.home_tcp_mm, abs=1e-3)
    assert T[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)
    # The reported pose is the DH forward kinematics placed by the base yaw (world = base rotated).
    T_dh = pin_sim.T_world_base @ forward_kinematics(pin_sim.q, pin_sim.tools.T_flange_tcp("pin"))
    np.testing.assert_allclose(T, T_dh, atol=1e-9)


def test_straight_line_follows_the_command_integral(pin_sim: ArmSim) -> None:
    p0 = np.array(pin_sim.reset(tcp_mm=(-60.0, 350.0, 150.0)).tcp_mm)
    v = np.array([40.0, 25.0, -20.0])  # mm/s, well within the joint speed limits
    worst = 0.0
    for k in range(1, 1501):
        st = pin_sim.step([*v, 0.0], DT)
        worst = max(worst, float(np.linalg.norm(np.array(st.tcp_mm) - (p0 + v * k * DT))))
        assert not st.limited and not st.outside_workspace
    assert worst < 0.01  # mm: within the IRB120 repeatability (SPEC §2)
    assert st.tcp_velocity_mm_s == pytest.approx(v, abs=0.5)
    assert pin_sim.T_world_tcp[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-4)  # still pointing down


def test_yaw_rate_turns_the_tool_about_vertical(pin_sim: ArmSim) -> None:
    pin_sim.reset()
    for _ in range(1000):
        st = pin_sim.step([0.0, 0.0, 0.0, 0.5], DT)
    assert st.tool_yaw_rad == pytest.approx(0.5, abs=1e-3)
    assert st.tcp_mm == pytest.approx(pin_sim.config.home_tcp_mm, abs=1e-3)


def _assert_limits(q: np.ndarray, q_prev: np.ndarray, qd: np.ndarray) -> None:
    assert np.all(q >= JOINT_LOWER_RAD) and np.all(q <= JOINT_UPPER_RAD)
    assert np.all(np.abs(qd) <= JOINT_SPEED_RAD_S * (1 + 1e-9))
    assert np.all(np.abs(q - q_prev) <= JOINT_SPEED_RAD_S * DT * (1 + 1e-9))


def test_joint_and_speed_limits_hold_under_random_extreme_commands(free_sim: ArmSim) -> None:
    rng = np.random.default_rng(11)
    q_prev = free_sim.q
    limited = 0
    for k in range(4000):
        if k % 200 == 0:  # hold each extreme command for 0.2 s so the arm reaches limits and singularities
            cmd = np.concatenate([rng.uniform(-3000.0, 3000.0, 3), rng.uniform(-20.0, 20.0, 1)])
        st = free_sim.step(cmd, DT)
        q = np.array(st.q_rad)
        _assert_limits(q, q_prev, np.array(st.qd_rad_s))
        assert np.all(np.isfinite(st.tcp_mm))
        limited += st.limited
        q_prev = q
    assert limited > 0  # the commands really were extreme enough to be limited


def test_a_hold_stops_a_lagging_arm_where_it_is_on_the_next_tick(free_sim: ArmSim) -> None:
    """A command beyond the joint speeds leaves the desired pose up to `max_tracking_error_mm` ahead; a
    stop (SPEC §9: within one control tick) must not let the feedback finish that move afterwards."""
    cap = free_sim.config.max_tracking_error_mm

    def lag() -> np.ndarray:
        for _ in range(300):
            st = free_sim.step([3000.0, 0.0, 0.0, 0.0], DT)
        assert st.limited, "the command outran the joints"
        return np.array(st.tcp_mm)

    p = lag()
    drift = np.array(free_sim.step([0.0] * 4, DT).tcp_mm) - p  # no hold: the feedback closes the lag
    assert np.linalg.norm(drift) > 0.01 * cap, "the setup builds a lag for the stop to matter"

    p = lag()
    free_sim.hold()
    for _ in range(100):
        st = free_sim.step([0.0] * 4, DT)
        assert st.tcp_mm == tuple(p) and st.tcp_velocity_mm_s == (0.0, 0.0, 0.0)
        assert st.qd_rad_s == (0.0,) * 6


def test_joint_position_limit_is_never_crossed(free_sim: ArmSim) -> None:
    # Spinning about the vertical drives j6 into its +400 deg stop and keeps pushing.
    q_prev = free_sim.q
    for _ in range(4000):
        st = free_sim.step([0.0, 0.0, 0.0, 8.0], DT)
        q = np.array(st.q_rad)
        _assert_limits(q, q_prev, np.array(st.qd_rad_s))
        q_prev = q
    assert st.limited
    assert max(st.q_rad[5], -st.q_rad[5]) == pytest.approx(math.radians(400.0), abs=math.radians(0.5))


def test_workspace_box_is_enforced(pin_sim: ArmSim) -> None:
    box = pin_sim.workspace
    for cmd in ([500.0, 0, 0, 0], [-500.0, 0, 0, 0], [0, 500.0, 0, 0], [0, -500.0, 0, 0], [0, 0, 500.0, 0], [0, 0, -500.0, 0]):
        pin_sim.reset()
        flagged = False
        for _ in range(2500):
            st = pin_sim.step(cmd, DT)
            assert box.contains(np.array(st.tcp_mm), tol=0.01)
            flagged |= st.outside_workspace
        assert flagged
        axis = int(np.flatnonzero(cmd[:3])[0])
        wall = box.hi[axis] if cmd[axis] > 0 else box.lo[axis]
        assert st.tcp_mm[axis] == pytest.approx(wall, abs=0.01)
        # Motion along the wall (the inward-free components) still works.
        side = (axis + 1) % 3
        before = st.tcp_mm[side]
        mid = 0.5 * (box.lo[side] + box.hi[side])
        v = [0.0, 0.0, 0.0, 0.0]
        v[side] = 20.0 if before < mid else -20.0
        for _ in range(100):
            st = pin_sim.step(v, DT)
        assert abs(st.tcp_mm[side] - before) == pytest.approx(2.0, abs=0.05)


def test_wrist_singularity_does_not_blow_up(free_sim: ArmSim) -> None:
    # j5 = 0 aligns j4 and j6; with j2 + j3 = 90 deg the forearm and the tool point straight down.
    st = free_sim.reset(q=np.radians([0.0, 30.0, 60.0, 0.0, 0.0, 0.0]))
    assert free_sim.T_world_tcp[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)
    assert st.singular
    q_prev = free_sim.q
    p0 = np.array(st.tcp_mm)
    seen_singular = 0
    for k in range(1000):
        cmd = [30.0, 0.0, 0.0, 0.0] if k < 500 else [0.0, 30.0, 0.0, 1.0]
        st = free_sim.step(cmd, DT)
        q = np.array(st.q_rad)
        _assert_limits(q, q_prev, np.array(st.qd_rad_s))
        seen_singular += st.singular
        q_prev = q
    assert seen_singular > 0
    # Damping trades accuracy for bounded joint speed, but the arm still goes where it is sent.
    assert np.array(st.tcp_mm) - p0 == pytest.approx([15.0, 15.0, 0.0], abs=1.0)


def test_commands_are_validated(pin_sim: ArmSim) -> None:
    with pytest.raises(ValueError, match="cmd must be 4 finite values"):
        pin_sim.step([1.0, 2.0, 3.0], DT)
    with pytest.raises(ValueError, match="cmd must be 4 finite values"):
        pin_sim.step([math.nan, 0.0, 0.0, 0.0], DT)
    with pytest.raises(ValueError, match="dt must be a positive"):
        pin_sim.step([0.0, 0.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="not reachable"):
        pin_sim.reset(tcp_mm=(0.0, 2000.0, 0.0))


def test_used_from_another_thread_raises(pin_sim: ArmSim) -> None:
    errors: list[BaseException] = []

    def use() -> None:
        try:
            pin_sim.step([0.0, 0.0, 0.0, 0.0], DT)
        except BaseException as e:  # noqa: BLE001 - the test inspects it
            errors.append(e)

    t = threading.Thread(target=use, name="intruder")
    t.start()
    t.join()
    assert len(errors) == 1 and isinstance(errors[0], WrongThreadError)
    assert "intruder" in str(errors[0])
    pin_sim.step([0.0, 0.0, 0.0, 0.0], DT)  # still fine on its own thread


def test_set_tool_moves_the_tcp_by_the_tool_length_difference(pin_sim: ArmSim) -> None:
    pin_sim.reset()
    q = pin_sim.q
    tcp_pin = pin_sim.T_world_tcp[:3, 3]
    pin_sim.set_tool("ring")
    assert pin_sim.tool == "ring"
    np.testing.assert_allclose(pin_sim.q, q)
    dz = pin_sim.tools.pin.length_mm - pin_sim.tools.ring.stem_length_mm
    np.testing.assert_allclose(pin_sim.T_world_tcp[:3, 3] - tcp_pin, [0.0, 0.0, dz], atol=1e-6)
    with pytest.raises(ValueError, match="tool must be"):
        pin_sim.set_tool("hammer")  # type: ignore[arg-type]


def test_two_sims_on_two_threads_are_independent() -> None:
    results: dict[str, tuple[float, ...]] = {}

    def run(name: str, vx: float) -> None:
        with ArmSim(ArmConfig(workspace=Box((-300.0, 200.0, 0.0), (300.0, 560.0, 400.0)))) as sim:
            for _ in range(500):
                st = sim.step([vx, 0.0, 0.0, 0.0], DT)
            results[name] = st.tcp_mm

    threads = [threading.Thread(target=run, args=(n, v)) for n, v in (("a", 20.0), ("b", -20.0))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results["a"][0] == pytest.approx(10.0, abs=0.05)
    assert results["b"][0] == pytest.approx(-10.0, abs=0.05)


def test_tool_quaternion_matches_pybullets_rotation_for_random_orientations() -> None:
    import pybullet as pb

    from app.transforms import quat_xyzw_from_matrix

    rng = np.random.default_rng(7)
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = np.array(pb.getMatrixFromQuaternion(q.tolist())).reshape(3, 3)
        got = np.array(quat_xyzw_from_matrix(R))
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-12  # q and -q are one rotation


def test_a_placed_pin_stops_at_the_bottomed_cap_and_slides_along_it(pin_sim: ArmSim, peg_spec: PegBoardSpec) -> None:
    """The virtual controller's arm meets solids as the stepped arm does: a station that sends the pin
    3 mm past the cap's travel finds it standing on the bottomed cap, on the button, no wrong hit."""
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    top, travel = board.pegs[2].button_top_z_mm, peg_spec.button_travel_mm
    x, y, _ = board.above_button_mm(2, 3.0)
    bottom = np.array(pin_sim.reset(tcp_mm=[x, y, top - travel]).q_rad)
    deep = np.array(pin_sim.reset(tcp_mm=[x, y, top - travel - 3.0]).q_rad)
    aside_deep = np.array(pin_sim.reset(tcp_mm=[x + 1.0, y, top - travel - 3.0]).q_rad)
    above = np.array(pin_sim.reset(tcp_mm=[x, y, top + 3.0]).q_rad)
    st = pin_sim.place(bottom, dt=0.004)
    assert not st.blocked and st.tcp_mm[2] == pytest.approx(top - travel, abs=1e-6)
    st = pin_sim.place(deep, dt=0.004)
    assert st.blocked  # the cap bottomed out last frame: no further down
    assert st.tcp_mm[2] == pytest.approx(top - travel, abs=1e-3)
    assert not np.allclose(st.q_rad, deep)
    assert not any(isinstance(e, PinHitWrong) for e in st.events)
    st = pin_sim.place(aside_deep, dt=0.004)
    assert st.blocked and st.tcp_mm[0] == pytest.approx(x + 1.0, abs=1e-3)  # the sideways part is kept
    assert st.tcp_mm[2] == pytest.approx(top - travel, abs=1e-3)
    assert not any(isinstance(e, PinHitWrong) for e in st.events)
    up = pin_sim.place(above, dt=0.004)  # away from the cap: nothing holds it
    assert not up.blocked and up.tcp_mm[2] == pytest.approx(top + 3.0, abs=1e-4)


def test_place_puts_the_joints_and_keeps_the_contacts_going(pin_sim: ArmSim, peg_spec: PegBoardSpec) -> None:
    """The virtual EGM controller's arm: joints in, the contact edges of each move out."""
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    top = board.pegs[2].button_top_z_mm
    above = np.array(pin_sim.reset(tcp_mm=board.above_button_mm(2, 3.0)).q_rad)
    x, y, _ = board.above_button_mm(2, 3.0)
    pressed = np.array(pin_sim.reset(tcp_mm=[x, y, top - 1.0]).q_rad)
    pin_sim.reset(q=above)
    st = pin_sim.place(pressed, dt=0.004)
    np.testing.assert_allclose(st.q_rad, pressed)
    assert st.tcp_mm[2] == pytest.approx(top - 1.0, abs=1e-6)
    assert any(isinstance(e, PinOnButton) and e.button_id == 2 for e in st.events)
    np.testing.assert_allclose(st.qd_rad_s, (pressed - above) / 0.004)
    assert not st.limited and not st.blocked
    back = pin_sim.place(above, dt=0.004)
    assert any(isinstance(e, PinOffButton) for e in back.events)
    assert pin_sim.place(np.radians([0, 0, 80.0, 0, 0, 0])).limited  # past j3's +70°: clipped
    assert np.degrees(pin_sim.q[2]) == pytest.approx(70.0)
    with pytest.raises(ValueError):
        pin_sim.place([0.0] * 5)
