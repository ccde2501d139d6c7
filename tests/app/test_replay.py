"""Trial replay: a trial recorded on the real loop, replayed in its own viser view, held against its samples.

Everything real: the station's lifespan, the virtual button box behind a pty, the control loop with
pybullet, the recorder on SQLite, the replay's viser server in its own process and a websocket client
that decodes what that server sends to a browser.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from app.db.blocks import read_samples
from app.replay import MAX_SPEED, MIN_SPEED
from app.settings import Settings
from app.sim.arm import ArmConfig
from app.transforms import quat_to_matrix
from app.viz.scene import link_poses, load_urdf
from tests.app.conftest import free_port, wait_for
from tests.hold import buttons, client_snapshot, hold_until
from tests.viz.conftest import Recorder, _run_client


@pytest.fixture
def station_settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", viser_port=0, replay_port=free_port(), _env_file=None)


def _recorded_trial(client, *, move_mm: float = 20.0) -> int:
    """A button trial on the loop: the tool moved right, then forward, then the experimenter stopped it."""
    study = client.post("/api/studies", json={"name": f"replay {time.monotonic_ns()}"}).json()
    sid = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "R01", "sex": "female"}).json()["id"]
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                           "phase": "practice"}).json()["id"]
    client.put("/api/virtual/buttons", json={"mask": 0})
    assert client.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    start = client.get("/api/teleop/state").json()["snapshot"]["tcp_mm"]
    _hold(client, 0b1000, axis=0, start=start, mm=move_mm)  # right: +x
    _hold(client, 0b0001, axis=1, start=start, mm=move_mm / 2)  # forward: +y
    client.put("/api/virtual/buttons", json={"mask": 0})
    time.sleep(0.1)
    assert client.post("/api/teleop/stop").status_code == 200
    wait_for(lambda: client.get(f"/api/trials/{tid}").json()["status"] != "running", 3)
    client.app.state.recorder.flush(10)
    return tid


def _hold(client, mask: int, *, axis: int, start: list[float], mm: float) -> None:
    """Hold a button until the tool has gone ``mm`` along ``axis`` (across a loaded host's safety stops)."""
    hold_until(client_snapshot(client), *buttons(client, mask), lambda s: abs(s["tcp_mm"][axis] - start[axis]) >= mm,
               timeout=60)


def _tcp_from_scene(q, base_yaw: float, model) -> np.ndarray:
    """Where the view draws the TCP for joints q (mm, world): the URDF frames it nests, turned by the base."""
    c, s = np.cos(base_yaw), np.sin(base_yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return R @ link_poses(model, q)["tcp"][:3, 3] * 1000.0


def test_a_recorded_trial_is_replayed_at_its_recorded_pose(client) -> None:
    tid = _recorded_trial(client)
    with client.app.state.sessionmaker() as db:
        rec = read_samples(db, trial_id=tid)
    t_ns = rec["t_ns"]
    tool = np.column_stack([rec["tool_x"], rec["tool_y"], rec["tool_z"]])
    joints = np.column_stack([rec[f"j{i}"] for i in range(1, 7)])
    assert np.ptp(tool[:, 0]) >= 19 and np.ptp(tool[:, 1]) >= 9, "the trial moved the tool along x and y"

    r = client.post("/api/replay", json={"trial_id": tid})
    assert r.status_code == 200, r.text
    st = r.json()
    assert st["n_samples"] == len(rec) and st["duration_s"] == pytest.approx((t_ns[-1] - t_ns[0]) / 1e9)
    assert st["playing"] is False and st["t_s"] == 0.0

    # A browser's view of the replay server: the scene it is sent.
    port = int(st["url"].rstrip("/").rsplit(":", 1)[1])
    ws = Recorder()
    thread = threading.Thread(target=_run_client, args=(f"ws://127.0.0.1:{port}", ws), daemon=True)
    wait_for(lambda: _connects(port), 60, step=0.2)  # the view process starts viser on the first replay
    thread.start()
    try:
        assert ws.replay_done.wait(20), ws.error
        model = load_urdf(_urdf("pin"))
        base_yaw = ArmConfig().base_yaw_rad
        # the tool moves at most this far in one sample period (physics of the recorded motion itself)
        step_mm = float(np.max(np.linalg.norm(np.diff(tool, axis=0), axis=1)))
        for frac in (0.1, 0.3, 0.55, 0.8, 1.0):
            t = frac * st["duration_s"]
            s = client.post("/api/replay/seek", json={"t_s": t}).json()
            i = s["sample"]["index"]
            # the sample shown is the last tick at or before t, and its values are the recorded ones
            assert t_ns[i] - t_ns[0] <= round(t * 1e9) and (i == len(rec) - 1 or t_ns[i + 1] - t_ns[0] > round(t * 1e9))
            assert s["sample"]["tool_mm"] == pytest.approx(tool[i].tolist(), abs=1e-9)
            # the recorded pose at time t (between two ticks) is within one tick's motion of the shown one
            exact = np.array([np.interp(t_ns[0] + t * 1e9, t_ns, tool[:, k]) for k in range(3)])
            assert np.linalg.norm(np.array(s["sample"]["tool_mm"]) - exact) <= step_mm + 1e-6
            # what the view draws: the joints it was sent put the TCP where the recorded tool was
            def shown(i: int = i) -> bool:  # the view process draws it, viser sends it in its next window
                wrapped = np.angle(np.exp(1j * (np.array(_joints_sent(ws, model)) - joints[i])))  # j6 wraps
                return float(np.max(np.abs(wrapped))) < 2e-4  # viser's float32 quaternions

            wait_for(shown, 30, step=0.05)
            q_view = _joints_sent(ws, model)
            drawn = _tcp_from_scene(np.array(q_view), base_yaw, model)
            assert np.linalg.norm(drawn - tool[i]) < 0.5, (frac, drawn, tool[i])  # 2e-4 rad at a 0.6 m reach
            assert np.linalg.norm(_tcp_from_scene(joints[i], base_yaw, model) - tool[i]) < 0.01
    finally:
        ws.stop.set()
        thread.join(5)

    # play at 8x: the replay clock runs at most eight times the wall clock (never ahead of its speed; a
    # starved host runs it slower, and real time at 1x is a benchmark figure, SPEC §8), and stops at the end
    client.post("/api/replay/seek", json={"t_s": 0.0})
    assert client.put("/api/replay/speed", json={"speed": MAX_SPEED}).json()["speed"] == 8.0
    t0 = time.monotonic()
    assert client.post("/api/replay/play").json()["playing"] is True
    wait_for(lambda: client.get("/api/replay").json()["t_s"] > 0.0, 30)
    s = client.get("/api/replay").json()
    wall = time.monotonic() - t0
    assert 0.0 < s["t_s"] <= min(8.0 * wall, st["duration_s"]) + 1e-6
    wait_for(lambda: not client.get("/api/replay").json()["playing"], 120)  # a hang guard, not a rate
    assert client.get("/api/replay").json()["t_s"] == pytest.approx(st["duration_s"])
    s = client.post("/api/replay/pause").json()
    assert s["playing"] is False
    assert client.put("/api/replay/speed", json={"speed": MIN_SPEED}).json()["speed"] == 0.25


def test_replay_refuses_bad_input_and_a_running_trial(client) -> None:
    assert client.get("/api/replay").status_code == 404  # nothing open yet
    assert client.post("/api/replay", json={"trial_id": 99999}).status_code == 404
    tid = _recorded_trial(client, move_mm=4.0)
    assert client.post("/api/replay", json={"trial_id": tid}).status_code == 200
    for speed in (0.1, 16, 0):
        r = client.put("/api/replay/speed", json={"speed": speed})
        assert r.status_code == 422 and "speed" in r.json()["detail"], r.text
    r = client.post("/api/replay/seek", json={"t_s": 1e6})
    assert r.status_code == 422 and "t_s" in r.json()["detail"]
    assert client.post("/api/replay/seek", json={"t_s": -1}).status_code == 422
    assert client.post("/api/replay", json={"trial_id": tid, "extra": 1}).status_code == 422
    # a trial that never ran on the loop has nothing to replay
    sid = client.get(f"/api/trials/{tid}").json()["subject_id"]
    idle = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                            "phase": "practice"}).json()["id"]
    r = client.post("/api/replay", json={"trial_id": idle})
    assert r.status_code == 409 and "running" in r.json()["detail"]  # it is running in the records
    client.post(f"/api/trials/{idle}/interrupt", json={"reason": "test"})
    r = client.post("/api/replay", json={"trial_id": idle})
    assert r.status_code == 422 and "no recorded samples" in r.json()["detail"]
    # while a trial runs on the loop, the replay refuses to open and to play
    assert client.post("/api/replay", json={"trial_id": tid}).status_code == 200
    running = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                               "phase": "practice"}).json()["id"]
    assert client.post(f"/api/trials/{running}/run", json={}).status_code == 200
    assert client.post("/api/replay", json={"trial_id": tid}).status_code == 409
    r = client.post("/api/replay/play")
    assert r.status_code == 409 and "running" in r.json()["detail"]
    client.post("/api/teleop/stop")


def _urdf(tool: str):
    from app.sim.irb120 import urdf_path

    return urdf_path(tool)


def _connects(port: int) -> bool:
    import socket

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _joints_sent(ws: Recorder, model) -> list[float]:
    """The joint angles of the last orientation the client got for each joint frame."""
    movable = {j.child: j for j in model.movable}
    # viser sends each orientation as a SetOrientationMessage (the joining client gets the current ones); a
    # frame never turned from its URDF origin gets none
    last: dict[str, list[float]] = {child: list(j.wxyz) for child, j in movable.items()}
    for m in ws.messages():
        leaf = str(m.get("name", "")).rsplit("/", 1)[-1]
        if leaf in movable and m.get("type") == "SetOrientationMessage":
            last[leaf] = list(m["wxyz"])
    out = []
    for child, j in movable.items():
        R0 = quat_to_matrix(np.asarray(j.wxyz))
        R = quat_to_matrix(np.asarray(last[child], float))
        rel = R0.T @ R  # rotation about the joint axis by q
        axis = np.asarray(j.axis, float)
        # angle about the axis from the rotation's skew part and its trace
        sin = 0.5 * np.dot(axis, [rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
        cos = (np.trace(rel) - 1.0) / 2.0
        out.append(float(np.arctan2(sin, cos)))
    return out
