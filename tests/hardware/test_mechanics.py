"""The pedal mechanics model against SPEC §4 and against physics derived by hand in the tests.

Expected numbers come from the SPEC (5.6 N, 9.6 N, Table 3, the stiffness figures), from hand
derivations written out here (stiffness at home, strut forces at a locked pose) or from identities
(forward o inverse kinematics, force balance, command = applied wrench).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hardware.pedal import (
    DEFAULT_GEOMETRY,
    Equilibrium,
    FootWrench,
    PedalGeometry,
    command_from_tared,
    command_matrix,
    command_wrench,
    equilibrium,
    forward_kinematics,
    guide_jacobian,
    guide_lengths,
    implied_lengths,
    in_workspace,
    pitch_cells,
    resultant,
    spring_forces,
    translation_range,
    yaw_range,
)

G = DEFAULT_GEOMETRY
K = 0.2  # N/mm, SPEC §4: 200 N/m
F0 = 5.6  # N, SPEC §4
L0 = 120.0  # mm, SPEC §4
LEVER_M = G.pitch_lever_mm / 1000.0


def random_workspace_poses(rng: np.random.Generator, n: int, *, margin_mm: float = 0.5) -> np.ndarray:
    poses = rng.uniform([-20.0, -20.0, -0.2], [20.0, 20.0, 0.2], size=(4 * n, 3))
    return poses[in_workspace(poses, tol_mm=-margin_mm)][:n]


# --- geometry --------------------------------------------------------------------------------------


def test_spec_spring_numbers_are_consistent() -> None:
    assert G.preload_n == pytest.approx(K * 28.0)
    assert G.preload_n == pytest.approx(F0)
    assert G.solid_length_mm == pytest.approx(100.0)
    assert G.solid_force_n == pytest.approx(9.6)
    assert G.slack_length_mm == pytest.approx(148.0)
    np.testing.assert_allclose(guide_lengths(np.zeros(3)), np.full(6, L0), atol=1e-12)


def test_inconsistent_geometry_is_refused() -> None:
    with pytest.raises(ValueError, match="preload"):
        dataclasses.replace(G, preload_n=6.0)
    with pytest.raises(ValueError, match="120"):
        dataclasses.replace(G, home_length_mm=121.0, solid_length_mm=101.0, slack_length_mm=149.0)
    with pytest.raises(ValueError, match="slack"):
        dataclasses.replace(G, pitch_preload_n=5.0)


def test_spring_force_law() -> None:
    lengths = np.array([90.0, 100.0, 110.0, 120.0, 148.0, 160.0])
    expected = [9.6, 9.6, F0 + K * 10.0, F0, 0.0, 0.0]
    np.testing.assert_allclose(spring_forces(lengths), expected, atol=1e-12)
    # Hooke's law inverted (SPEC: the report's Eq. 3 has the sign flipped): more force, shorter guide.
    # A reading below the spring's force at the extension stop (148 - 145 mm) x 0.2 N/mm = 0.6 N means the
    # stop pulls: the guide is 145 mm long.
    np.testing.assert_allclose(implied_lengths(np.array([F0, 7.6, 3.6, 9.6, 20.0, 0.0])),
                               [120.0, 110.0, 130.0, 100.0, 100.0, 145.0])


# --- home ------------------------------------------------------------------------------------------


def test_home_is_equilibrium_with_preload_on_every_cell() -> None:
    eq = equilibrium(FootWrench())
    np.testing.assert_allclose(eq.pose, 0.0, atol=1e-12)
    np.testing.assert_allclose(eq.forces8[:6], F0, atol=1e-12)
    np.testing.assert_allclose(eq.forces8[6:], G.pitch_preload_n, atol=1e-12)
    assert eq.mode == "elastic" and not eq.solid.any() and not eq.pitch_at_stop
    np.testing.assert_allclose(resultant(np.zeros(3), np.full(6, F0)), 0.0, atol=1e-12)
    np.testing.assert_allclose(command_wrench(G.rest_forces_n), 0.0, atol=1e-12)


# --- workspace (Table 3, Fig. 22) ----------------------------------------------------------------


def test_translation_limits_are_twenty_mm_where_a_spring_goes_solid() -> None:
    x_lo, x_hi = translation_range(axis=0)
    y_lo, y_hi = translation_range(axis=1)
    assert (x_lo, x_hi) == pytest.approx((-20.0, 20.0), abs=1e-6)
    assert (y_lo, y_hi) == pytest.approx((-20.0, 20.0), abs=1e-6)
    # Exactly there: +x makes guides 4 and 6 solid, +y guide 2, -y guide 1.
    np.testing.assert_allclose(guide_lengths(np.array([20.0, 0.0, 0.0]))[[3, 5]], 100.0, atol=1e-12)
    np.testing.assert_allclose(guide_lengths(np.array([0.0, 20.0, 0.0]))[1], 100.0, atol=1e-12)
    np.testing.assert_allclose(guide_lengths(np.array([0.0, -20.0, 0.0]))[0], 100.0, atol=1e-12)


def test_yaw_limit_and_x_range_at_ten_degrees() -> None:
    lo, hi = yaw_range()
    assert math.degrees(hi) == pytest.approx(12.45, abs=0.03)  # SPEC 12.45, Table 3 12.5
    assert lo == pytest.approx(-hi, abs=1e-9)
    x_lo, x_hi = translation_range(axis=0, yaw_rad=math.radians(10.0))
    assert x_hi == pytest.approx(3.4, abs=0.05)
    assert x_lo == pytest.approx(-3.4, abs=0.05)
    with pytest.raises(ValueError, match="outside the workspace"):
        translation_range(axis=0, yaw_rad=math.radians(13.0))


# --- kinematics ------------------------------------------------------------------------------------


def test_forward_kinematics_inverts_guide_lengths() -> None:
    rng = np.random.default_rng(20180703)
    poses = random_workspace_poses(rng, 300)
    assert len(poses) >= 200
    lengths = guide_lengths(poses)
    np.testing.assert_allclose(forward_kinematics(lengths), poses, atol=1e-8)
    for pose, row in zip(poses[:20], lengths[:20], strict=True):
        np.testing.assert_allclose(forward_kinematics(row), pose, atol=1e-8)
        np.testing.assert_allclose(forward_kinematics(row, guess=pose + [0.5, -0.5, 0.01]), pose, atol=1e-8)


def test_forward_kinematics_ignores_guides_with_zero_weight() -> None:
    pose = np.array([3.0, -4.0, math.radians(2.0)])  # SPEC's check pose for the report's closed form
    lengths = guide_lengths(pose)
    wrong = lengths.copy()
    wrong[1] = 148.0  # a slack guide: only a lower bound is known
    weights = np.array([1, 0, 1, 1, 1, 1], dtype=float)
    np.testing.assert_allclose(forward_kinematics(wrong, weights=weights), pose, atol=1e-8)


def test_jacobian_matches_finite_differences() -> None:
    pose = np.array([4.0, -6.0, 0.07])
    h = np.array([1e-6, 1e-6, 1e-8])
    numeric = np.stack(
        [(guide_lengths(pose + np.eye(3)[j] * h[j]) - guide_lengths(pose - np.eye(3)[j] * h[j])) / (2 * h[j])
         for j in range(3)], axis=1)
    np.testing.assert_allclose(guide_jacobian(pose), numeric, rtol=1e-6, atol=1e-6)


# --- stiffness at home (SPEC §4 check figures) ----------------------------------------------------


def spring_wrench_at(pose: np.ndarray) -> np.ndarray:
    return resultant(pose, spring_forces(guide_lengths(pose)))


def test_home_stiffness_matches_spec_and_hand_derivation() -> None:
    h = 1e-4
    kx = (spring_wrench_at(np.array([h, 0, 0]))[0] - spring_wrench_at(np.array([-h, 0, 0]))[0]) / (2 * h)
    ky = (spring_wrench_at(np.array([0, h, 0]))[1] - spring_wrench_at(np.array([0, -h, 0]))[1]) / (2 * h)
    hr = math.radians(1e-3)
    kyaw = (spring_wrench_at(np.array([0, 0, hr]))[2] - spring_wrench_at(np.array([0, 0, -hr]))[2]) / 2e-3
    # SPEC §4: about -0.71 N/mm, -0.21 N/mm, -0.053 N*m per degree.
    assert kx == pytest.approx(-0.71, abs=0.005)
    assert ky == pytest.approx(-0.21, abs=0.005)
    assert kyaw == pytest.approx(-0.053, abs=0.0005)
    # By hand: axial springs -k per guide along the motion, plus the preload's geometric term +F0/l per
    # guide moved sideways (a compressed guide turned sideways pushes further out).
    assert kx == pytest.approx(-4 * K + 2 * F0 / L0, rel=1e-6)
    assert ky == pytest.approx(-2 * K + 4 * F0 / L0, rel=1e-6)
    # Yaw (N*mm/rad): guides 3-6 have lever 105 mm across their axis (-k * 105^2 each); each preloaded
    # guide adds F0 * (b_along^2 / l + b_along): guides 1-2 b_along = 150 mm, guides 3-6 60 mm.
    yaw_hand = -4 * K * 105.0**2 + F0 * (2 * (150.0**2 / L0 + 150.0) + 4 * (60.0**2 / L0 + 60.0))
    assert kyaw == pytest.approx(yaw_hand * math.pi / 180.0 / 1000.0, rel=1e-5)


# --- equilibrium -----------------------------------------------------------------------------------


def random_wrenches(rng: np.random.Generator, n: int, scale: tuple[float, float, float, float]) -> list[FootWrench]:
    return [FootWrench(*row) for row in rng.normal(0.0, scale, size=(n, 4))]


def check_balance(w: FootWrench, eq: Equilibrium, *, foot: bool = False) -> None:
    """Statics at the answer: the cells balance the wrench the foot applies (the given one without a foot),
    solid guides at 100 mm push, guides at their extension stop (145 mm) pull, the rest follow Hooke."""
    applied = eq.applied
    assert applied is not None
    if not foot:
        assert applied == w
    else:  # the strapped foot changes only Fx and M
        assert (applied.fy_n, applied.pitch_nm) == (w.fy_n, w.pitch_nm)
    lengths = guide_lengths(eq.pose)
    spring = resultant(eq.pose, eq.forces8[:6])
    np.testing.assert_allclose(spring + [applied.fx_n, applied.fy_n, applied.m_nm], 0.0, atol=1e-7)
    assert np.all(lengths >= G.solid_length_mm - 1e-7)
    assert np.all(lengths <= G.extension_stop_mm + 1e-7)
    assert not np.any(eq.solid & eq.at_stop)
    np.testing.assert_allclose(lengths[eq.solid], G.solid_length_mm, atol=1e-7)
    np.testing.assert_allclose(lengths[eq.at_stop], G.extension_stop_mm, atol=1e-7)
    assert np.all(eq.strut_n[eq.solid] >= -1e-9) and np.all(eq.strut_n[eq.at_stop] <= 1e-9)
    free = ~(eq.solid | eq.at_stop)
    np.testing.assert_allclose(eq.forces8[:6][free], spring_forces(lengths)[free], atol=1e-9)
    np.testing.assert_allclose(eq.forces8[:6][eq.solid], G.solid_force_n + eq.strut_n[eq.solid], atol=1e-9)
    at_stop_force = K * (G.slack_length_mm - G.extension_stop_mm)  # 0.6 N
    np.testing.assert_allclose(eq.forces8[:6][eq.at_stop], at_stop_force + eq.strut_n[eq.at_stop], atol=1e-9)
    contact = eq.solid.any() or eq.at_stop.any()
    assert eq.mode == ("isometric" if contact or eq.pitch_at_stop else "elastic")


def test_equilibrium_balances_the_foot_wrench_elastic() -> None:
    rng = np.random.default_rng(1)
    for w in random_wrenches(rng, 60, (2.0, 1.0, 0.12, 1.0)):
        eq = equilibrium(w)
        check_balance(w, eq)
        if not eq.solid.any():
            np.testing.assert_allclose(command_wrench(eq.forces8), [w.fx_n, w.fy_n, w.pitch_nm / LEVER_M, w.m_nm],
                                       atol=1e-7)


def test_equilibrium_balances_the_foot_wrench_isometric() -> None:
    rng = np.random.default_rng(2)
    isometric = 0
    for w in random_wrenches(rng, 60, (12.0, 8.0, 0.8, 4.0)):
        eq = equilibrium(w)
        check_balance(w, eq)
        isometric += bool(eq.solid.any())
        # The cells carry the strut and stop forces too, so the command still recovers the foot's wrench.
        np.testing.assert_allclose(command_wrench(eq.forces8), [w.fx_n, w.fy_n, w.pitch_nm / LEVER_M, w.m_nm],
                                   atol=1e-6)
    assert isometric >= 30


def test_warm_start_follows_a_trajectory_and_agrees_with_cold_solves() -> None:
    t = np.linspace(0.0, 2.0, 400)
    prev = None
    for ti in t:
        w = FootWrench(3.0 * math.sin(2.1 * ti), 2.0 * math.sin(1.3 * ti), 0.2 * math.sin(1.7 * ti), math.sin(ti))
        prev = equilibrium(w, guess=prev)
        check_balance(w, prev)
        if ti in t[::40]:
            cold = equilibrium(w)
            np.testing.assert_allclose(prev.pose, cold.pose, atol=1e-7)


def test_signs_follow_table_4() -> None:
    right = equilibrium(FootWrench(fx_n=2.0))
    assert right.pose[0] > 0 and command_wrench(right.forces8)[0] > 0
    assert right.forces8[3] > F0 and right.forces8[2] < F0  # right guides compressed
    forward = equilibrium(FootWrench(fy_n=2.0))
    assert forward.pose[1] > 0 and command_wrench(forward.forces8)[1] > 0
    assert forward.forces8[1] > F0 > forward.forces8[0]  # the front spring compresses
    supination = equilibrium(FootWrench(m_nm=0.2))
    assert supination.pose[2] > 0 and command_wrench(supination.forces8)[3] > 0
    toe_up = equilibrium(FootWrench(pitch_nm=1.0))
    assert toe_up.pitch_rad > 0 and command_wrench(toe_up.forces8)[2] > 0
    assert toe_up.forces8[6] > G.pitch_preload_n > toe_up.forces8[7]


def test_isometric_cell_rises_linearly_with_the_push_past_the_limit() -> None:
    # Forward: the pedal stops at y = 20 mm with guide 2 solid; by symmetry nothing else moves and the
    # strut lies along y (direction cosine 1), so every extra newton of push lands on cell 2.
    fy_limit = -spring_wrench_at(np.array([0.0, 20.0, 0.0]))[1]
    for extra in (0.5, 5.0, 50.0):
        eq = equilibrium(FootWrench(fy_n=fy_limit + extra))
        np.testing.assert_allclose(eq.pose, [0.0, 20.0, 0.0], atol=1e-9)
        assert eq.solid.tolist() == [False, True, False, False, False, False]
        assert eq.forces8[1] == pytest.approx(G.solid_force_n + extra, abs=1e-8)
    # Right: guides 4 and 6 go solid together and share the extra push equally.
    fx_limit = -spring_wrench_at(np.array([20.0, 0.0, 0.0]))[0]
    for extra in (1.0, 10.0):
        eq = equilibrium(FootWrench(fx_n=fx_limit + extra))
        assert eq.forces8[3] == pytest.approx(G.solid_force_n + extra / 2, abs=1e-8)
        assert eq.forces8[5] == pytest.approx(G.solid_force_n + extra / 2, abs=1e-8)
    # Yaw: guides 3 and 6 lock at the yaw limit. Extra moment dM splits over the two struts, each with
    # lever |R b x u| at the locked pose, so each cell gains dM / (2 lever): slope from geometry.
    yaw = yaw_range()[1]
    pose = np.array([0.0, 0.0, yaw])
    c, s = math.cos(yaw), math.sin(yaw)
    b3 = np.array([c * -60.0 - s * 105.0, s * -60.0 + c * 105.0])
    d3 = b3 - np.array([-180.0, 105.0])
    u3 = d3 / np.linalg.norm(d3)
    lever_m = abs(b3[0] * u3[1] - b3[1] * u3[0]) / 1000.0
    m_limit = -spring_wrench_at(pose)[2]
    readings = []
    for extra in (0.1, 0.2, 0.3):
        eq = equilibrium(FootWrench(m_nm=m_limit + extra))
        np.testing.assert_allclose(eq.pose, pose, atol=1e-8)
        readings.append(eq.forces8[[2, 5]])
    readings = np.array(readings)
    np.testing.assert_allclose(np.diff(readings, axis=0), 0.1 / (2 * lever_m), rtol=1e-6)
    np.testing.assert_allclose(readings[0], G.solid_force_n + 0.1 / (2 * lever_m), rtol=1e-6)


def test_pitch_is_linear_to_the_stop_then_the_loaded_cell_keeps_reading() -> None:
    stop = G.pitch_torque_at_stop_nm
    assert 2.0 <= stop <= 3.0  # the chosen default: a moderate ankle torque
    pitch, f7, f8, at_stop = pitch_cells(stop / 2)
    assert pitch == pytest.approx(math.radians(5.0))
    assert not at_stop
    assert f7 - G.pitch_preload_n == pytest.approx(G.pitch_preload_n - f8)
    for torque in (-6.0, -stop, -1.0, 0.0, 1.0, stop, 4.0, 6.0):
        pitch, f7, f8, at_stop = pitch_cells(torque)
        assert abs(pitch) <= math.radians(10.0) + 1e-12
        assert (f7 - G.pitch_preload_n) - (f8 - G.pitch_preload_n) == pytest.approx(torque / LEVER_M)
        assert f7 >= 0 and f8 >= 0
    beyond = [pitch_cells(t) for t in (4.0, 5.0, 6.0)]
    assert all(b[0] == pytest.approx(math.radians(10.0)) and b[3] for b in beyond)
    assert beyond[1][1] - beyond[0][1] == pytest.approx(1.0 / LEVER_M)  # toe cell rises
    assert beyond[1][2] == pytest.approx(beyond[0][2])  # heel cell keeps its stop reading


# --- command wrench --------------------------------------------------------------------------------


def test_command_from_tared_and_vectorised_command() -> None:
    rng = np.random.default_rng(3)
    forces = np.array([equilibrium(w).forces8 for w in random_wrenches(rng, 12, (3.0, 2.0, 0.2, 1.0))])
    batch = command_wrench(forces)
    assert batch.shape == (12, 4)
    for row, expected in zip(forces, batch, strict=True):
        np.testing.assert_allclose(command_wrench(row), expected, atol=1e-9)
    np.testing.assert_allclose(command_from_tared(forces - G.rest_forces_n), batch, atol=1e-9)
    np.testing.assert_allclose(command_from_tared(np.zeros(8)), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="8"):
        command_wrench(np.zeros(6))


def test_command_matrix_is_the_linearisation_at_home() -> None:
    c = command_matrix()
    assert c.shape == (8, 4)
    h = 1e-4
    numeric = np.stack([(command_from_tared(h * e) - command_from_tared(-h * e)) / (2 * h) for e in np.eye(8)])
    # The nonlinear command is only defined on consistent cell sets; its derivative along arbitrary
    # cell changes goes through the least-squares pose, as does the matrix.
    np.testing.assert_allclose(c, numeric, atol=1e-6)
    w = FootWrench(0.5, -0.3, 0.03, 0.5)
    tared = equilibrium(w).forces8 - G.rest_forces_n
    np.testing.assert_allclose(tared @ c, [0.5, -0.3, 0.5 / LEVER_M, 0.03], rtol=0.02, atol=1e-3)


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        equilibrium(FootWrench(fx_n=math.nan))
    with pytest.raises(ValueError, match="pose"):
        guide_lengths(np.zeros(2))
    with pytest.raises(ValueError, match="lengths"):
        forward_kinematics(np.zeros(5))


def test_custom_geometry_changes_the_model() -> None:
    stiffer = PedalGeometry(spring_rate_n_per_mm=0.4, preload_n=11.2)
    eq = equilibrium(FootWrench(fx_n=2.0), stiffer)
    soft = equilibrium(FootWrench(fx_n=2.0))
    assert 0 < eq.pose[0] < soft.pose[0]
    np.testing.assert_allclose(command_wrench(eq.forces8, stiffer)[0], 2.0, atol=1e-7)


def test_the_pedal_alone_still_buckles_but_stays_balanced_and_warm_starts_from_there() -> None:
    # Without a foot holding it, a solid front guide is a pinned column that buckles above ~12.6 N
    # (docs/PEDAL.md): a backward push with supination turns the pedal until guide 1 reaches its
    # extension stop. Whatever the pose, the solve must end balanced and feasible, cold or warm.
    push = FootWrench(-2.0774, 10.3794, 0.6095)
    corner = equilibrium(push)
    check_balance(push, corner)
    assert corner.mode == "isometric" and corner.at_stop[0] and corner.pose[1] > 20.0
    # A new push that keeps the corner locked only changes the contact forces: the warm start is already
    # at the right pose, so Newton needs few steps.
    w = FootWrench(-2.2, 11.0, 0.65)
    warm = equilibrium(w, guess=corner)
    check_balance(w, warm)
    check_balance(w, equilibrium(w))
    assert warm.iterations <= 6
