"""The virtual controller process (`python -m app.sim.controller`) against the test's own station side.

Every figure is read on the controller's clock: its header seqno (one per message) and ``tm`` (4 ms
per frame), never a wall-clock rate, so a loaded machine changes how long a test takes, not what it
checks. The station side is the test's: an `EgmSensorLink` (the station's own link, as the station
will use it), or a raw UDP socket that reads every datagram and sends targets the link would never
send (out of range, far away), to check the controller's own limits."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from hardware.arm.egm import EGM_ERROR, EGM_RUNNING, EgmSensorLink, RobotState, decode_robot, encode_sensor
from hardware.arm.limits import JOINT_SPEED_RAD_S, within_limits

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0  # pybullet's import and the arm's IK on a loaded 2-core machine
TOL = 1e-9  # radians: the wire carries degrees as doubles


@dataclass
class Controller:
    proc: subprocess.Popen[str]
    address: tuple[str, int]
    first_line: str
    lines: list[str] = field(default_factory=list)

    def finish(self, timeout_s: float = 20.0) -> dict[str, object]:
        """Close stdin (the parent's lifeline) and return the STATUS it printed on the way out."""
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=timeout_s)
        assert self.proc.stdout is not None
        self.lines = self.proc.stdout.read().splitlines()
        status = [line for line in self.lines if line.startswith("STATUS ")]
        assert status, self.lines
        return dict(json.loads(status[-1].split(" ", 1)[1]))


@contextlib.contextmanager
def controller(station_port: int, *args: str) -> Iterator[Controller]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.sim.controller", "--station", f"127.0.0.1:{station_port}", "--watch-stdin",
         *args],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=ROOT)
    try:
        assert proc.stdout is not None
        line = _first_line(proc)
        assert line.startswith("EGM 127.0.0.1:") and line.endswith(f"-> 127.0.0.1:{station_port}"), line
        host, port = line.split()[1].rsplit(":", 1)
        yield Controller(proc, (host, int(port)), line)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()


def _first_line(proc: subprocess.Popen[str]) -> str:
    assert proc.stdout is not None
    os.set_blocking(proc.stdout.fileno(), False)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line:
            os.set_blocking(proc.stdout.fileno(), True)
            return line.strip()
        if proc.poll() is not None:
            raise AssertionError(f"the controller ended with {proc.returncode} before its first line")
        time.sleep(0.01)
    raise AssertionError("the controller printed no first line")


def assert_within_speeds(states: list[RobotState]) -> None:
    """Between any two messages read, no joint moved faster than its SPEC §2 speed on the robot's tm."""
    for a, b in zip(states, states[1:], strict=False):
        assert b.tm_ms > a.tm_ms
        step = np.abs(np.subtract(b.joints_rad, a.joints_rad))
        assert np.all(step <= JOINT_SPEED_RAD_S * (b.tm_ms - a.tm_ms) / 1000.0 + TOL), (a.seqno, b.seqno)


# --- against the station's own link -------------------------------------------------------------------------
def test_the_station_link_drives_the_arm_and_the_arm_holds_when_it_stops_answering() -> None:
    with EgmSensorLink(port=0, host="127.0.0.1") as link, controller(link.port) as ctl:
        first = link.receive(timeout_s=10.0)
        assert first is not None and first.addr == ctl.address
        assert first.motors_on and first.rapid_running
        q0 = np.array(first.joints_rad)
        goal = q0 + np.radians([40.0, 0.0, 100.0, 0.0, -20.0, 0.0])  # j3 asked past +70°
        seen = [first]
        state: RobotState | None = first
        # answer until the arm stands at the goal (j3 at its range's end), at most 2 000 messages
        for _ in range(2000):
            assert state is not None
            link.answer(state, goal)
            state = link.receive(timeout_s=5.0)
            assert state is not None
            seen.append(state)
            if np.allclose(state.joints_rad, seen[-2].joints_rad, rtol=0.0, atol=TOL) and \
                    np.degrees(state.joints_rad[2]) == pytest.approx(70.0):
                break
        assert within_limits(state.joints_rad)
        np.testing.assert_allclose(state.joints_rad, np.clip(goal, -np.inf, np.radians([165, 110, 70, 160, 120, 400])),
                                   rtol=0.0, atol=1e-9)
        assert all(within_limits(s.joints_rad) for s in seen)
        assert_within_speeds(seen)
        assert state.egm_running
        # the controller's seqno rose by one per message: nothing lost, no restart, in order
        st = link.status()
        assert st.robot_lost == 0 and st.robot_restarts == 0 and st.corrupt == 0
        assert st.last_robot_seqno == st.received
        assert [s.seqno for s in seen] == sorted({s.seqno for s in seen})

        # keep moving, then stop answering: EGM stops within the comm timeout and a few cycles of tm
        moving_goal = q0 + np.radians([-40.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        for _ in range(10):
            assert state is not None
            link.answer(state, moving_goal)
            state = link.receive(timeout_s=5.0)
        assert state is not None
        last_answered = state
        last_target = link.answer(state, moving_goal)
        assert last_target is not None
        silent: list[RobotState] = []
        while not silent or silent[-1].tm_ms - last_answered.tm_ms < 400:
            s = link.receive(timeout_s=5.0)
            assert s is not None
            silent.append(s)
        stopped = next(i for i, s in enumerate(silent) if s.egm_state == EGM_ERROR)
        # the last answer is read by a frame after the one it answered; the arm holds at the first frame
        # 100 ms of the controller's tm after the frame that took it (`planned` says which one did)
        applied = next(s for s in silent if s.planned_joints_rad is not None
                       and np.allclose(s.planned_joints_rad, last_target, rtol=0.0, atol=TOL))
        assert silent[stopped].tm_ms - last_answered.tm_ms >= 104
        assert silent[stopped].tm_ms - applied.tm_ms >= 100 > silent[stopped - 1].tm_ms - applied.tm_ms
        held = silent[stopped].joints_rad
        assert all(s.joints_rad == held and s.egm_state == EGM_ERROR for s in silent[stopped:])
        assert silent[stopped].planned_joints_rad == held  # planned = where it stands
        assert all(s.egm_state == EGM_RUNNING for s in silent[:stopped])

        # answering again resumes following: the link steps on from its last target, which the held arm
        # had reached, so the new target is within reach (no reset_target needed)
        state = silent[-1]
        resumed: list[RobotState] = []
        for _ in range(50):
            link.answer(state, moving_goal)
            state = link.receive(timeout_s=5.0)
            assert state is not None
            resumed.append(state)
        assert resumed[-1].egm_running and resumed[-1].joints_rad != held
        assert_within_speeds(silent + resumed)
        last_seqno = state.seqno

        status = ctl.finish()  # stdin closed: the controller ends and says what it counted
        assert ctl.proc.returncode == 0
        assert status["sent"] >= last_seqno and status["comm_timeouts"] >= 1 and status["resumes"] >= 1
        assert status["corrupt"] == 0 and status["foreign"] == 0 and status["refused"] == 0



# --- against a raw socket: targets the station's link would never send -------------------------------------
class RawStation:
    """A station that reads every controller datagram and answers whatever it is told to."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.port = int(self.sock.getsockname()[1])
        self.states: list[RobotState] = []
        self.seqno = 0

    def next(self, timeout_s: float = 5.0) -> RobotState:
        self.sock.settimeout(timeout_s)
        data, addr = self.sock.recvfrom(65536)
        s = decode_robot(data, addr=(str(addr[0]), int(addr[1])))
        self.states.append(s)
        return s

    def answer(self, s: RobotState, joints_rad: np.ndarray) -> None:
        self.seqno += 1
        self.sock.sendto(encode_sensor(seqno=self.seqno, tm_ms=0, joints_rad=joints_rad), s.addr)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw() -> Iterator[RawStation]:
    r = RawStation()
    yield r
    r.close()


COMM_TIMEOUT_MS = 250  # longer than the default: the test's own thread may stall on a loaded machine


def test_far_and_out_of_range_targets_are_followed_at_speed_held_on_silence_and_refused_after(raw: RawStation) -> None:
    with controller(raw.port, "--comm-timeout", str(COMM_TIMEOUT_MS / 1000)) as ctl:
        s = raw.next(timeout_s=10.0)
        q0 = np.array(s.joints_rad)
        # j1 150° away and j3 past its range: each answer a hair different, so `planned` says which came
        targets = []
        for k in range(20):
            s = raw.next()
            t = q0 + np.radians([150.0 + 1e-3 * k, 0.0, 120.0, 0.0, 0.0, 0.0])
            targets.append(t)
            raw.answer(s, t)
        last_target = targets[-1]
        while raw.states[-1].tm_ms - s.tm_ms < COMM_TIMEOUT_MS + 400:
            raw.next()
        states = raw.states
        # every message, seqno one by one from 1
        assert [x.seqno for x in states] == list(range(1, len(states) + 1))
        assert all(within_limits(x.joints_rad) for x in states)
        assert_within_speeds(states)
        applied = next(i for i, x in enumerate(states) if x.planned_joints_rad is not None and
                       np.allclose(x.planned_joints_rad, np.clip(last_target, None, np.radians(
                           [165, 110, 70, 160, 120, 400])), rtol=0.0, atol=1e-9))
        assert np.degrees(states[applied].planned_joints_rad[2]) == pytest.approx(70.0)  # clipped to range
        hold = next(i for i, x in enumerate(states) if x.egm_state == EGM_ERROR)
        # held at the first frame COMM_TIMEOUT_MS after the one that applied the last answer, on tm
        assert states[hold].tm_ms - states[applied].tm_ms >= COMM_TIMEOUT_MS > \
            states[hold - 1].tm_ms - states[applied].tm_ms
        assert all(x.egm_state == EGM_RUNNING for x in states[:hold])
        # j1 at 250 °/s: exactly 1° per 4 ms of tm from the frame before the first far target was taken,
        # until the hold or until it stands at the target (a test thread stalled between its answers on a
        # loaded machine lets the controller's clock run on: the arm may arrive before its last answer)
        first_far = next(i for i, x in enumerate(states) if x.planned_joints_rad is not None
                         and x.planned_joints_rad[0] > q0[0] + np.radians(100))
        travel_ms = states[hold - 1].tm_ms - states[first_far - 1].tm_ms
        goal_deg = float(np.degrees(last_target[0] - q0[0]))
        for a, b in zip(states[applied:hold - 1], states[applied + 1:hold], strict=True):
            assert b.joints_rad[0] > a.joints_rad[0] or a.joints_rad[0] == pytest.approx(last_target[0], abs=1e-9)
        held = states[hold].joints_rad
        assert all(x.joints_rad == held for x in states[hold:])
        assert np.degrees(held[0] - q0[0]) == pytest.approx(min(travel_ms / 4, goal_deg), abs=1e-6)

        # a far target after the timeout is refused: the arm keeps holding
        for _ in range(5):
            raw.answer(raw.states[-1], np.array(held) + np.radians([30.0, 0, 0, 0, 0, 0]))
            raw.next()
        for _ in range(3):
            x = raw.next()
            assert x.joints_rad == held and x.egm_state == EGM_ERROR
        # one within reach (12.5° of j1 travel) resumes
        near = np.array(held) + np.radians([-5.0, 0, 0, 0, 0, 0])
        raw.answer(raw.states[-1], near)
        for _ in range(30):
            raw.answer(raw.next(), near)
        after = raw.states[-1]
        assert after.egm_state == EGM_RUNNING and np.allclose(after.joints_rad, near, rtol=0.0, atol=1e-9)
        status = ctl.finish()
    # (a second timeout may come while the controller ends: nobody answers then)
    assert status["refused"] >= 1 and status["comm_timeouts"] >= 1 and status["resumes"] == 1
    assert status["sent"] >= raw.states[-1].seqno


def test_sigterm_ends_it_and_no_station_is_no_error(raw: RawStation) -> None:
    """Nobody answers: the controller holds from the start, its clock goes on, SIGTERM ends it."""
    with controller(raw.port) as ctl:
        states = [raw.next(timeout_s=10.0)]
        while states[-1].tm_ms - states[0].tm_ms < 200:
            states.append(raw.next())
        assert [x.seqno for x in states] == list(range(1, len(states) + 1))
        assert all(x.joints_rad == states[0].joints_rad for x in states)
        assert states[-1].egm_state == EGM_ERROR
        assert all(x.tm_ms % 4 == 0 for x in states)
        ctl.proc.send_signal(signal.SIGTERM)
        out, _ = ctl.proc.communicate(timeout=10)
        assert ctl.proc.returncode == 0
        status = json.loads(out.splitlines()[-1].split(" ", 1)[1])
        assert status["answers"] == 0 and status["comm_timeouts"] == 1 and status["sent"] >= len(states)


def test_a_solid_stops_the_arm_and_the_feedback_says_where_it_stands(raw: RawStation) -> None:
    """A station that sends the pin 3 mm past a button cap's travel (a lagging operator pressing on): the
    arm stands on the bottomed cap, its feedback joints say so, and it lifts off again when told."""
    from app.sim.arm import PLACE_STEP_MM
    from app.sim.boards import load_peg_board, load_tools
    from app.sim.kinematics import ArmConfig, DLSController

    board = load_peg_board().board(0)
    peg = board.pegs[2]
    travel = load_peg_board().button_travel_mm
    model = DLSController(ArmConfig(), load_tools().T_flange_tcp("pin"))
    x, y, _ = board.above_button_mm(2, 3.0)
    above = model.solve_ik(np.array([x, y, peg.button_top_z_mm + 3.0]), 0.0)
    deep = model.solve_ik(np.array([x, y, peg.button_top_z_mm - travel - 3.0]), 0.0, q_seed=above)

    def tcp_z(s: RobotState) -> float:
        return float(model.world_fk(np.asarray(s.joints_rad))[0][2, 3])

    q0 = ",".join(f"{v:.9f}" for v in np.degrees(above))
    with controller(raw.port, "--board", "peg", "--q0", q0, "--comm-timeout", str(COMM_TIMEOUT_MS / 1000)) as ctl:
        s = raw.next(timeout_s=10.0)
        assert tcp_z(s) == pytest.approx(peg.button_top_z_mm + 3.0, abs=1e-3)
        pressing = []
        for _ in range(150):  # 0.6 s of controller time: far longer than the 6 mm take at joint speed
            raw.answer(s, deep)
            s = raw.next()
            pressing.append(tcp_z(s))
        bottom = peg.button_top_z_mm - travel
        # checked every PLACE_STEP_MM on the way: at most one such step past the bottom, then it stands
        assert bottom - PLACE_STEP_MM <= min(pressing) < bottom
        assert pressing[-1] == pytest.approx(min(pressing), abs=1e-6)
        for _ in range(150):
            raw.answer(s, above)
            s = raw.next()
        assert tcp_z(s) == pytest.approx(peg.button_top_z_mm + 3.0, abs=1e-3)  # lifted off: not stuck
        status = ctl.finish()
    assert int(status["blocked"]) > 0 and status["comm_timeouts"] == 0
