"""STATION_ARM=egm: the station answers an IRC5's EGM messages and the arm goes where the foot pushes (issue 21).

A whole station (virtual pedal behind a pty, the loop in a thread and in its own process) listens on an
EGM port; the robot side is the test's own `tests.hardware.egm_peer`, in a second process, which sends
an EgmRobot message every 4 ms and moves its joints toward each answer as an IRC5 would. Nothing of the
virtual controller's code (app/sim/controller.py) is on this path, and the station never imports pybullet
into a loop that drives an EGM arm.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.settings import Settings
from app.sim.boards import load_tools
from app.sim.kinematics import ArmConfig, DLSController
from hardware.arm.limits import JOINT_SPEED_RAD_S
from tests.app.conftest import started, wait_for

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
CYCLE_S = 0.004  # SPEC §2: the controller sends every 4 ms
LOST_S = 0.1  # SPEC §9: 100 ms without a message is a lost arm


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _model() -> DLSController:
    return DLSController(ArmConfig(), load_tools().T_flange_tcp("pin"))


def _tcp(ctl: DLSController, q: list[float]) -> np.ndarray:
    return ctl.world_fk(np.asarray(q))[0][:3, 3]


BOTH_LOOPS = pytest.mark.parametrize("egm_station", ["thread", "process"], indirect=True)
# the EGM arm is the same Teleop in both loops (the process loop runs it in a child); the bench's runs and
# scoring are checked on the default, the process loop, and the answered-message contract on both
PROCESS_LOOP = pytest.mark.parametrize("egm_station", ["process"], indirect=True)


@pytest.fixture(scope="module")
def egm_station(request, tmp_path_factory) -> Iterator[tuple[TestClient, int]]:
    port = _free_udp_port()
    settings = Settings(data_dir=tmp_path_factory.mktemp(request.param) / "data", viser_port=0,
                        control_process=request.param == "process", arm="egm", arm_port=port,
                        arm_start_speed_mm_s=100.0, buttons_port="none", board_port="virtual",
                        _env_file=None)
    for client in started(settings):
        def first_snapshot(c: TestClient = client) -> bool:
            return "arm" in c.get("/api/teleop/state").json()["snapshot"]

        wait_for(first_snapshot, 30)
        yield client, port


def _peer(port: int, cycles: int, q0: np.ndarray) -> subprocess.Popen:
    """The robot side in its own process; pace "answered": message k+1 waits for the answer to k (or 5 s)."""
    return subprocess.Popen(
        [sys.executable, "-m", "tests.hardware.egm_peer", "--port", str(port), "--cycles", str(cycles),
         "--q0=" + ",".join(f"{v:.12f}" for v in q0), "--pace", "answered"],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)


def _report(proc: subprocess.Popen, timeout: float) -> dict:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out
    return json.loads(out.strip().splitlines()[-1])


def _arm(c: TestClient) -> dict:
    return c.get("/api/teleop/state").json()["snapshot"]["arm"]


@BOTH_LOOPS
def test_every_message_is_answered_and_the_arm_goes_the_way_the_foot_pushes(egm_station) -> None:
    c, port = egm_station
    ctl = _model()
    home = np.asarray(ArmConfig().home_tcp_mm)
    q0 = ctl.solve_ik(home, 0.0)
    c.put("/api/virtual/foot", json={})
    answered_before = _arm(c)["answered"]
    peer = _peer(port, cycles=1000, q0=q0)  # 4 s of the controller's clock
    try:
        wait_for(lambda: _arm(c)["connected"] and _arm(c)["answered"] > answered_before + 100, 30)
        c.put("/api/virtual/foot", json={"fx": 6.0})  # SPEC §3: +Fx (to the right) drives the tool to +x
        time.sleep(1.0)
        c.put("/api/virtual/foot", json={})
        rep = _report(peer, 120)
    finally:
        if peer.poll() is None:
            peer.kill()
    sent, answers = rep["sent"], rep["answers"]
    assert len(sent) == 1000 and rep["undecodable"] == 0
    # one answer to each message, in order, none timed out on the robot's side
    assert [a[0] for a in answers] == sent and rep["answer_timeouts"] == 0
    tcp = np.array([_tcp(ctl, q) for q in rep["positions"]])
    move = tcp[-1] - tcp[0]
    assert move[0] > 5.0, f"the arm did not follow the push to the right: moved {np.round(move, 2)} mm"
    assert abs(move[1]) + abs(move[2]) < 0.2 * move[0], f"the arm moved off the push's direction: {move}"
    # stopped when the foot let go: the last half second (125 messages) stands still
    tail = tcp[-125:]
    assert np.max(np.linalg.norm(tail - tail[-1], axis=1)) < 0.05
    # no answer ever asked a joint to move faster than its SPEC §2 speed over one 4 ms cycle
    targets = np.array([a[1] for a in answers])
    steps = np.abs(np.diff(targets, axis=0))
    assert np.all(steps <= JOINT_SPEED_RAD_S * 5 * CYCLE_S + 1e-9)
    # the controller went quiet: a lost arm, shown on the console's snapshot and as an event
    wait_for(lambda: not _arm(c)["connected"], 5)
    events = c.get("/api/teleop/events").json()
    assert any(e["kind"] == "arm_lost" for e in (events if isinstance(events, list) else events["events"]))


@PROCESS_LOOP
def test_a_run_starts_with_a_move_over_the_boards_and_a_lost_arm_interrupts_it(egm_station) -> None:
    c, port = egm_station
    ctl = _model()
    low = np.array([80.0, 380.0, 60.0])  # beside the start, below the safe height
    q0 = ctl.solve_ik(low, 0.0)
    peer = _peer(port, cycles=2500, q0=q0)  # 10 s: enough to reach the start at 100 mm/s, then silence
    try:
        wait_for(lambda: _arm(c)["connected"], 30)
        started_run = c.post("/api/teleop/run", json={"task": "peg", "interface": "pedal", "kind": "practice"})
        assert started_run.status_code == 200, started_run.text
        start = np.asarray(started_run.json()["tcp_mm"])
        assert np.linalg.norm(start - np.asarray(ArmConfig().home_tcp_mm)) < 0.5  # the peg start: home
        rep = _report(peer, 180)
    finally:
        if peer.poll() is None:
            peer.kill()
    tcp = np.array([_tcp(ctl, q) for q in rep["positions"]])
    reached = int(np.argmax(np.linalg.norm(tcp - start, axis=1) < 0.5))
    assert reached > 0, "the arm never reached the start"
    # on the way it rose first and crossed over the boards at the safe height, never lower than it began
    path = tcp[:reached]
    assert path[:, 2].min() >= low[2] - 0.5
    across = path[np.linalg.norm(path[:, :2] - low[:2], axis=1) > 5.0]
    assert across[:, 2].min() >= 150.0 - 1.0
    # the controller fell silent during the practice: interrupted, and it says why
    wait_for(lambda: c.get("/api/teleop/state").json()["snapshot"]["run"] is None, 5)
    last = c.get("/api/teleop/results").json()
    last = (last if isinstance(last, list) else last["results"])[-1]
    assert last["status"] == "interrupted" and "lost arm" in last["result"]["stop_reason"]
    assert c.post("/api/teleop/run", json={"task": "peg", "interface": "pedal"}).status_code == 409


@PROCESS_LOOP
def test_on_a_real_bench_the_board_scores_presses_and_wire_contacts(egm_station) -> None:
    """No simulation at all: the presses and the wire contact are the board's frames (SPEC §5)."""
    c, port = egm_station
    ctl = _model()
    peer = _peer(port, cycles=3000, q0=ctl.solve_ik(np.asarray(ArmConfig().home_tcp_mm), 0.0))
    try:
        wait_for(lambda: _arm(c)["connected"], 30)
        r = c.post("/api/teleop/run", json={"task": "peg", "interface": "pedal", "kind": "trial"})
        assert r.status_code == 200, r.text
        board = {}
        for peg in (3, 1, 5, 2, 4):
            board = c.put("/api/virtual/board", json={"tap": peg}).json()
        assert board["board"]["leds"] == 0b11111  # the board toggled each LED itself (SPEC §5)
        wait_for(lambda: c.get("/api/teleop/state").json()["snapshot"]["run"] is None, 10)
        peg_result = c.get("/api/teleop/results").json()[-1]
        assert peg_result["status"] == "completed", peg_result
        presses = peg_result["result"]["presses"]
        assert [p["button_id"] for p in presses] == [2, 0, 4, 1, 3] and peg_result["result"]["contacts_from"] == "board"

        r = c.post("/api/teleop/run", json={"task": "wire", "interface": "pedal", "kind": "practice"})
        assert r.status_code == 200, r.text
        def alarm() -> bool:
            return bool(c.get("/api/teleop/state").json()["snapshot"]["run"]["alarm"])

        # the snapshot the web process holds follows the loop's by up to a few of its ticks
        wait_for(lambda: (c.get("/api/teleop/state").json()["snapshot"]["run"] or {}).get("task") == "wire", 5)

        assert not alarm()
        c.put("/api/virtual/board", json={"wire": True})  # the board's circuit closes: scoring hears it
        wait_for(alarm, 5)
        c.put("/api/virtual/board", json={"wire": False})
        wait_for(lambda: not alarm(), 5)
        stopped = c.post("/api/teleop/stop").json()
        assert stopped["result"]["contacts_from"] == "board"
        _report(peer, 120)
    finally:
        if peer.poll() is None:
            peer.kill()


def test_a_loop_on_an_egm_arm_never_loads_pybullet() -> None:
    code = ("import sys, numpy as np\n"
            "from app.teleop import Teleop, TeleopConfig\n"
            "from app.control.egm_arm import EgmArmConfig\n"
            "t = Teleop(pedal=None, buttons=None, tared=lambda a: np.zeros(8),\n"
            "           config=TeleopConfig(arm_link=EgmArmConfig(port=0))).start()\n"
            "t.stop()\n"
            "print('pybullet' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"
