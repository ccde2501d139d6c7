"""The strapped foot (hardware/pedal/foot.py) and the extension stops (PedalGeometry.extension_stop_mm).

Numbers come from the report (Table 3: +-20 mm, +-12.5 degrees; Fig. 22: no room to translate at the
yaw limit; 3.7.2: past a limit the pose does not change and the loaded cell takes the extra push), from
SPEC §4 (the 9.6 N solid force) and from the buckling load of a pinned strut derived in foot.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hardware.pedal import DEFAULT_GEOMETRY as G
from hardware.pedal import FootWrench, command_wrench, equilibrium, guide_lengths, in_workspace, yaw_range
from hardware.pedal.foot import DEFAULT_FOOT, StrappedFoot, buckling_load_n
from hardware.pedal.statics import resultant

SMALL = ((0.5, 0.02), (-0.4, -0.03), (0.3, -0.01), (0.0, 0.0))  # (Fx N, M N*m): a slight lateral/twist leak


def test_buckling_load_of_the_default_foot_is_twice_the_heaviest_push() -> None:
    # The guides alone: 100 mm / (1/0.707 + 150^2/3040) ~ 11 N (the full model buckles at ~12.6 N).
    assert buckling_load_n(0.0, 0.0) == pytest.approx(100.0 / (1 / 0.707 + 150.0**2 / 3025.4), rel=1e-3)
    assert DEFAULT_FOOT.buckling_load_n == pytest.approx(200.0, rel=1e-9)
    # The model agrees: a tiny twist is amplified by P / (P_crit - P), 1.0 at 100 N for P_crit = 200 N.
    w = FootWrench(0.0, 100.0, 0.001)
    eq = equilibrium(w, foot=DEFAULT_FOOT)
    yaw_cmd = DEFAULT_FOOT.commanded_pose(w)[1]
    assert (eq.pose[2] - yaw_cmd) / yaw_cmd == pytest.approx(100.0 / (200.0 - 100.0), rel=0.15)
    with pytest.raises(ValueError, match="stiffness"):
        StrappedFoot(yaw_stiffness_nm_per_rad=-1.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_push_up_to_100_n_with_a_slight_twist_does_not_snap(sign: float) -> None:
    loaded = 1 if sign > 0 else 0  # forward loads the front guide 2, backward the back guide 1
    fy_limit = 4.0 + 0.2 * 2.0  # ~4.5 N reaches y = +-20 mm (the springs' slight non-linearity aside)
    guess = None
    for fy in np.linspace(2.0, 100.0, 50):
        for fx, m in SMALL:
            w = FootWrench(fx, sign * fy, m)
            eq = equilibrium(w, foot=DEFAULT_FOOT, guess=guess)
            # The cells measure the wrench the foot applies (its Fy and pitch are the commanded ones).
            a = eq.applied
            assert a is not None and a.fy_n == w.fy_n
            np.testing.assert_allclose(command_wrench(eq.forces8), [a.fx_n, a.fy_n, 0.0, a.m_nm], atol=1e-6)
            np.testing.assert_allclose(resultant(eq.pose, eq.forces8[:6]) + [a.fx_n, a.fy_n, a.m_nm], 0, atol=1e-7)
            # No snap: the buckled pedal goes to ~(9.5 mm, 35 mm, 18 degrees); held, it stays within a fifth
            # of the 12.45 degree yaw limit and under 3 mm (a slight leak amplified by P / (P_crit - P) <= 1).
            assert abs(math.degrees(eq.pose[2])) < 2.5, f"{w}: the pedal turned (snapped) to {eq.pose}"
            assert abs(eq.pose[0]) < 3.0 and not eq.at_stop.any()
            if fy > 6.0:  # past the y limit: only the loaded guide is solid, the pose stays at the limit
                assert eq.solid.tolist() == [i == loaded for i in range(6)]
                # The solid 100 mm guide holds the centre at 20 mm; tilting it (t) and turning B (yaw) by
                # a degree or two lets the centre pass by (1 - cos) of those angles: a few tenths of a mm.
                tilt = math.asin((eq.pose[0] - sign * 150.0 * math.sin(eq.pose[2])) / 100.0)
                past_mm = 100.0 * (1 - math.cos(tilt)) + 150.0 * (1 - math.cos(eq.pose[2]))
                assert abs(eq.pose[1]) == pytest.approx(20.0 + past_mm, abs=1e-6) and past_mm < 0.3
                # 3.7.2: the loaded cell takes the extra push (direction cosine ~1 at a small tilt).
                assert eq.forces8[loaded] == pytest.approx(G.solid_force_n + fy - fy_limit, rel=0.02, abs=0.3)
        guess = eq
    # The same push on the pedal alone snaps into yaw (the failure this foot removes).
    alone = equilibrium(FootWrench(0.5, sign * 60.0, 0.02))
    assert abs(math.degrees(alone.pose[2])) > 4.0


def test_a_pure_moment_or_lateral_push_is_applied_exactly_even_past_the_limits() -> None:
    for w in (FootWrench(m_nm=0.3), FootWrench(m_nm=-3.0), FootWrench(fx_n=8.0), FootWrench(fx_n=-40.0)):
        eq = equilibrium(w, foot=DEFAULT_FOOT)
        alone = equilibrium(w)
        np.testing.assert_allclose(eq.pose, alone.pose, atol=1e-6)
        assert eq.applied.fx_n == pytest.approx(w.fx_n, abs=1e-5)
        assert eq.applied.m_nm == pytest.approx(w.m_nm, abs=1e-5)
        np.testing.assert_allclose(eq.forces8, alone.forces8, atol=1e-5)


def test_extension_stops_give_table_3_and_fig_22() -> None:
    # Pure yaw +-12.43 degrees (SPEC 12.45, Table 3 12.5) with or without the stops: it is set by the
    # diagonal guides going solid, and the opposite diagonals stay inside the 145 mm stop there.
    stopped = G  # the default geometry has the 145 mm stops
    assert stopped.extension_stop_mm == 145.0
    lo, hi = yaw_range(stopped)
    assert math.degrees(hi) == pytest.approx(12.45, abs=0.03) and lo == pytest.approx(-hi)
    assert 144.0 < guide_lengths(np.array([0.0, 0.0, hi])).max() < stopped.extension_stop_mm
    # Fig. 22: the room to translate shrinks to nothing at the yaw limit, and there is none beyond.
    xs = np.linspace(-40.0, 40.0, 321)
    grid = np.array([(x, y) for x in xs for y in xs])
    cell_mm2 = (xs[1] - xs[0]) ** 2

    def room_mm2(yaw_deg: float, geom=stopped) -> float:
        poses = np.column_stack([grid, np.full(len(grid), math.radians(yaw_deg))])
        return float(in_workspace(poses, geom).sum() * cell_mm2)

    # At yaw 0 the room holds the +-20 mm square of Table 3 (combined x and y reach a little further).
    home_room = room_mm2(0.0)
    assert home_room >= 40.0 * 40.0 > room_mm2(10.0) > room_mm2(12.3)
    assert room_mm2(12.3) < 0.01 * home_room  # 0.13 degrees short of the limit: under 1 % is left
    assert room_mm2(12.6) == 0.0 and room_mm2(15.0) == 0.0 and room_mm2(18.0) == 0.0
    # Without the stops the two lobes at |y| ~ 20-35 mm reach 18 degrees (against Fig. 22).
    no_stop = dataclasses.replace(G, extension_stop_mm=math.inf)
    assert room_mm2(15.0, no_stop) > 10.0
    # Pushes within the isometric range at yaw 0 never reach a stop: the longest guide in the +-20 mm
    # square is 141.42 mm (the x-y corner), 3.6 mm short of 145 mm.
    corners = np.array([[sx * 20.0, sy * 20.0, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    assert guide_lengths(corners).max() == pytest.approx(math.hypot(140.0, 20.0), abs=1e-9)
    with pytest.raises(ValueError, match="extension stop"):
        dataclasses.replace(G, extension_stop_mm=110.0)
