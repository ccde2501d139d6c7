"""`python -m app demo`: whole trials through the full path, run as a user runs them (a subprocess).

Each demo starts a virtual device process behind a real pty, the serial link, the control loop with the
arm (the virtual controller over EGM and its board, by default; pybullet's arm in the loop with `--arm
sim`), and the A3 scoring; the assertions come from A3.4 and from geometry, not from a previous
output. The pure parts of the operator (the inverse of the rate law through the pedal's statics, the
button modulation, the peg route) are checked on their own first, with no process.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.__main__ import main as app_main
from app.control.buttons import BACKWARD, DOWN, FORWARD, LEFT, RIGHT, UP, ButtonLawConfig
from app.control.ratelaw import ForceRateLaw
from app.demo import OperatorConfig, PegOperator, sigma_delta_mask, wrench_for_velocity
from app.sim.arm import ArmConfig
from app.sim.boards import load_peg_board, load_tools, load_wire_boards
from hardware.pedal.geometry import DEFAULT_GEOMETRY
from hardware.pedal.statics import FootWrench, command_from_tared, equilibrium

ROOT = Path(__file__).resolve().parents[2]
PEG_LIMIT_S = 300.0  # SPEC §7 / A3.4.1: five minutes


def run_demo(*args: str, timeout: float = 200.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app", "demo", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


# --------------------------------------------------------------------------------------- pure parts


@pytest.mark.parametrize("v", [(20.0, 0, 0, 0), (0, -20.0, 0, 0), (0, 0, 20.0, 0), (0, 0, -45.0, 0),
                               (0, 0, 0, 0.2), (30.0, -20.0, 10.0, 0), (3.0, 3.0, 3.0, 0)])
def test_the_foot_wrench_for_a_velocity_comes_back_as_that_velocity_through_statics_and_the_law(v) -> None:
    """Foot wrench -> pedal equilibrium -> eight cell forces -> statics -> force-rate law = the wanted v."""
    v = np.asarray(v, float)
    w = wrench_for_velocity(v)
    eq = equilibrium(FootWrench(*w), DEFAULT_GEOMETRY)
    tared = np.asarray(eq.forces8) - DEFAULT_GEOMETRY.rest_forces_n
    got = ForceRateLaw().command(command_from_tared(tared, DEFAULT_GEOMETRY))
    np.testing.assert_allclose(got, v, atol=0.05)


def test_pitch_torque_carries_fz_over_the_pitch_lever_and_rest_is_zero() -> None:
    w = wrench_for_velocity(np.array([0.0, 0.0, 10.0, 0.0]))
    law = ForceRateLaw().config
    fz = 10.0 / law.gain[2] + law.zero.high[2]  # SPEC §6 shift deadband: speed starts at the band edge
    assert w[3] == pytest.approx(fz * DEFAULT_GEOMETRY.pitch_lever_mm / 1000.0)  # toe up = +z
    assert w[:3].tolist() == [0.0, 0.0, 0.0]
    assert wrench_for_velocity(np.zeros(4)).tolist() == [0.0, 0.0, 0.0, 0.0]


def test_button_modulation_averages_to_the_wanted_speed_on_the_spec_bits() -> None:
    acc = np.zeros(3)
    speed, n = 25.0, 1000
    counts = {b: 0 for b in (FORWARD, BACKWARD, LEFT, RIGHT, UP, DOWN)}
    for _ in range(n):
        mask = sigma_delta_mask(np.array([7.5, -25.0, 0.0]), speed, acc)
        for b in counts:
            counts[b] += bool(mask & b)
    assert abs(counts[RIGHT] - 0.3 * n) <= 1  # +x at 30 % of the level: right held 30 % of the ticks
    assert counts[BACKWARD] == n  # -y at the level speed: held throughout
    assert counts[LEFT] == counts[FORWARD] == counts[UP] == counts[DOWN] == 0


def test_peg_route_presses_every_button_from_above_and_never_enters_a_peg() -> None:
    """A kinematic point following the operator: lateral motion only above the caps, into each from above."""
    board = load_peg_board().board(0)
    spec = board.spec
    pin_r = load_tools().pin.diameter_mm / 2
    cfg = OperatorConfig()
    tcp = np.asarray(ArmConfig().home_tcp_mm, float)
    op = PegOperator(board, tcp, cfg)
    done = [False] * len(board.pegs)
    dt = 1.0 / cfg.rate_hz
    for k in range(20_000):
        v = op.step(tcp, done, now_s=k * dt)
        tcp = tcp + v * dt
        for pg in board.pegs:
            r = math.hypot(tcp[0] - pg.x_mm, tcp[1] - pg.y_mm)
            body_top = pg.button_top_z_mm - spec.button_height_mm
            assert not (r < spec.peg_diameter_mm / 2 + pin_r and tcp[2] < body_top), f"inside peg {pg.peg_id}"
            if r > spec.button_diameter_mm / 2 - pin_r:  # off the cap's top: never at or below it
                assert not (r < spec.button_diameter_mm / 2 + pin_r and tcp[2] <= pg.button_top_z_mm)
            depth = pg.button_top_z_mm - tcp[2]
            if r <= 1.5 and 0.5 <= depth <= spec.button_travel_mm:
                done[pg.peg_id] = True  # the press criterion's depth (its dwell is a matter of time)
        if all(done):
            break
    assert all(done), f"pressed {done} after {k} ticks"
    assert sorted(op.order) == list(range(len(board.pegs)))


def test_peg_operator_backs_off_and_pushes_again_when_held_on_a_cap_top() -> None:
    """A plant that holds the tip on the first cap's top (the sim can, within Bullet's 1 µm margin) until
    the tip has left it: the operator must back off, push again and get the press."""
    board = load_peg_board().board(0)
    cfg = OperatorConfig()
    tcp = np.asarray(ArmConfig().home_tcp_mm, float)
    op = PegOperator(board, tcp, cfg)
    first = board.pegs[op.order[0]]
    done = [False] * len(board.pegs)
    held = True
    dt = 1.0 / cfg.rate_hz
    for k in range(5_000):
        tcp = tcp + op.step(tcp, done, now_s=k * dt) * dt
        if held and math.hypot(tcp[0] - first.x_mm, tcp[1] - first.y_mm) < 6.0:
            if tcp[2] < first.button_top_z_mm:
                tcp[2] = first.button_top_z_mm  # stopped on the top surface
            if op.retries > 0 and tcp[2] > first.button_top_z_mm + 1.0:
                held = False  # backed off: the next push goes in
        if first.button_top_z_mm - tcp[2] >= 0.5:
            done[first.peg_id] = True
            break
    assert done[first.peg_id], f"no press after {k} ticks (tip at {tcp.round(2).tolist()})"
    assert op.retries == 1


# ------------------------------------------------------------------------------------- whole trials


def _press_bound_mm(order: list[int], arrangement: int = 0) -> float:
    """Shortest TCP path from home through the presses: straight lines between the button tops, less how
    far a counted press can be from a top's centre (inside the cap's disc, within its travel)."""
    board = load_peg_board().board(arrangement)
    spec = board.spec
    slack = math.hypot(spec.button_diameter_mm / 2, spec.button_travel_mm)
    pts = [np.asarray(ArmConfig().home_tcp_mm, float)]
    pts += [np.array([board.pegs[i].x_mm, board.pegs[i].y_mm, board.pegs[i].button_top_z_mm]) for i in order]
    legs = [float(np.linalg.norm(b - a)) for a, b in zip(pts, pts[1:], strict=False)]
    return sum(legs) - slack * (2 * len(order) - 1)


@pytest.mark.slow
# the demo's four trials on the default arm (issue 21): the buttons' peg trial here, the pedal's on the
# emulated pedal firmware (tests/firmware/test_station_on_firmware.py), both wire trials below; the pedal's
# peg trial runs here with pybullet's arm in the loop, the other press source
@pytest.mark.parametrize(("interface", "arm"), [("buttons", "virtual"), ("pedal", "sim")])
def test_peg_demo_completes_a_clean_successful_trial(interface: str, arm: str) -> None:
    """On the default virtual controller the board's switch is the press; in the 1 kHz loop on pybullet's
    own arm (`--arm sim`) the press criterion is the scoring's (depth and dwell)."""
    # the buttons at their fastest level (ButtonLawConfig: 50 mm/s), so the operator's 45 mm/s cruise is not cut to 25
    level = ["--level", "2"] if interface == "buttons" else []
    r = run_demo("peg", "--interface", interface, "--arm", arm, *level)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    if interface == "buttons":
        assert out["button_speed_mm_s"] == ButtonLawConfig().levels_mm_s[2]
    assert out["status"] == "completed"
    assert out["task"] == "peg" and out["interface"] == interface
    res = out["result"]
    assert res["completed"] is True and res["phase"] == "completed"
    assert out["presses"] == 5 and sorted(out["order"]) == [0, 1, 2, 3, 4]  # A3.4.1: five buttons
    assert res["leds"] == ["on"] * 5
    assert out["n_wrong_hits"] == 0 and out["wrong_hits"] == []  # a careful operator
    assert out["success"] is True and out["failure_reason"] is None
    assert 0.0 < out["completion_time_s"] <= PEG_LIMIT_S
    first, last = res["presses"][0], res["presses"][-1]
    assert last["t_s"] - first["t_s"] == pytest.approx(out["completion_time_s"], abs=1e-6)  # first to last light
    if arm == "sim":
        assert res["contacts_from"] == "simulation"
        assert all(p["depth_mm"] >= 0.5 and p["dwell_ms"] >= 30.0 for p in res["presses"])  # the press criterion
    else:
        assert res["contacts_from"] == "board"  # each press is a BOARD frame's button closing (SPEC §5)
    assert out["path_length_mm"] >= _press_bound_mm(out["order"])


@pytest.mark.slow
@pytest.mark.parametrize("interface", ["pedal", "buttons"])
def test_wire_demo_rides_from_the_start_plate_to_the_other(interface: str) -> None:
    r = run_demo("wire", "--interface", interface)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["status"] == "completed" and out["success"] is True
    assert out["result"]["contacts_from"] == "board"  # the virtual controller's board circuit (SPEC §5)
    assert (out["start_plate"], out["finish_plate"]) == ("a", "b")  # the finish is the opposite plate
    t = out["completion_time_s"]
    assert t > 0
    assert out["collisions"] >= 0 and out["collisions"] == len(out["collision_intervals"])
    if interface == "pedal":
        assert out["collisions"] == 0  # the pedal operator's continuous push keeps the ring off the wire
    assert 0.0 <= out["collision_time_s"] <= t
    assert sum(c["duration_s"] for c in out["collision_intervals"]) == pytest.approx(out["collision_time_s"],
                                                                                      abs=1e-6)
    assert all(0.0 <= c["start_s"] <= c["end_s"] <= t + 1e-9 for c in out["collision_intervals"])
    # The ring centre starts touching plate a and ends with its tube on plate b's face; the 2.5 mm wire
    # stays inside the 14 mm ring, so the centre ends within the ring's play of the wire's end height.
    board = load_wire_boards()[out["wire_path"]]
    ring = load_tools().ring
    play = ring.inner_diameter_mm / 2 - board.wire_diameter_mm / 2
    dx = (board.plates[1].box.lo[0] - ring.tube_diameter_mm / 2) - board.start_tcp_mm("a")[0]
    dz = abs(board.points_mm[-1][2] - board.points_mm[0][2]) - 2 * play
    assert out["path_length_mm"] >= math.hypot(dx, max(dz, 0.0))


@pytest.mark.slow
def test_a_trial_that_runs_out_of_time_exits_1_with_its_partial_result() -> None:
    r = run_demo("peg", "--interface", "buttons", "--timeout", "3", timeout=60)
    assert r.returncode == 1, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["status"] == "timed_out" and out["success"] is False
    assert out["presses"] < 5  # 3 s of wall clock cannot reach five buttons at 25 mm/s


@pytest.mark.parametrize(("args", "needle"), [
    (["peg", "--interface", "feet"], "--interface"),
    (["maze", "--interface", "pedal"], "task"),
    (["wire", "--interface", "pedal", "--path", "w1x1"], "w1x1"),
    (["peg", "--interface", "pedal", "--arrangement", "99"], "--arrangement"),
    (["peg", "--interface", "pedal", "--level", "1"], "--level"),
    (["peg", "--interface", "buttons", "--rate", "0"], "--rate"),
])
def test_bad_arguments_exit_2_with_a_message_naming_them(args: list[str], needle: str, capsys) -> None:
    """`python -m app demo ...` parses in app.demo.main before anything starts: checked in-process."""
    with pytest.raises(SystemExit) as exit_:
        app_main(["demo", *args])
    assert exit_.value.code == 2
    out = capsys.readouterr()
    assert needle in out.err
    assert out.out == ""


@pytest.mark.integration
def test_the_demo_command_is_what_python_m_app_runs() -> None:
    """One bad argument through a real interpreter: `python -m app demo` reaches the same parser."""
    r = run_demo("peg", "--interface", "feet", timeout=60)
    assert r.returncode == 2 and "--interface" in r.stderr and r.stdout == ""
