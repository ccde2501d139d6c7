"""The station as the study's memory: captures recorded at full rate and fitted, trials run on the loop.

Everything real: the app's lifespan (Alembic on a SQLite file, the recorder thread), the virtual pedal
and button box processes behind ptys, the control loop with pybullet.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.db.blocks import count_samples, read_samples
from hardware.virtual.script import DIRECTION_WRENCH
from tests.app.conftest import wait_for
from tests.hold import buttons, client_snapshot, foot, hold_until
from tests.signin import as_role

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # whole stations recording runs


@pytest.fixture
def client(shared_client_both_loops):
    """Every test here runs with the loop in a thread and in a process (app/loop.py's contract), on one
    station per loop kind: each test sets the interface it drives and leaves no run or e-stop behind."""
    return shared_client_both_loops

SINGLES = ("L", "R", "F", "B", "TU", "TD", "S", "P")


def _subject(client) -> int:
    study = client.post("/api/studies", json={"name": f"station test {time.monotonic_ns()}"})
    assert study.status_code == 201, study.text
    subject = client.post(f"/api/studies/{study.json()['id']}/subjects", json={"code": "S01", "sex": "male"})
    assert subject.status_code == 201, subject.text
    return subject.json()["id"]


def _samples(client, **where) -> int:
    factory = client.app.state.sessionmaker
    client.app.state.recorder.flush(10)
    with factory() as s:
        return count_samples(s, **where)


def _capture(client, sid: int, direction: str, hold_s: float) -> int:
    wrench = DIRECTION_WRENCH[direction]
    client.put("/api/virtual/foot", json=dict(zip(("fx", "fy", "m", "pitch"), map(float, wrench), strict=True)))
    time.sleep(0.15)  # the foot is at the extreme before the capture starts: the capture is the hold
    cap = client.post(f"/api/subjects/{sid}/captures",
                      json={"interface": "pedal", "direction": direction.lower() if direction == "REST" else direction,
                            "repetition": 1})
    assert cap.status_code == 201, cap.text
    follower = client.app.state.station.captures
    # the route told the capture recorder: it records this capture now, with nothing polling for it
    assert follower.active == (cap.json()["id"], cap.json()["started_ns"])
    time.sleep(hold_s)
    done = client.post(f"/api/captures/{cap.json()['id']}/finish", json={"status": "completed"})
    assert done.status_code == 200, done.text
    assert follower.active is None
    return cap.json()["id"]


def test_captures_are_recorded_at_full_rate_and_fitted_into_the_subjects_mapping(client):
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    sid = _subject(client)
    hold = 0.6
    pedal = client.app.state.station.virtual["pedal"]
    dropped_before = pedal.command()["frames_dropped"]
    ids = {d: _capture(client, sid, d, hold) for d in ("REST", *SINGLES)}
    client.put("/api/virtual/foot", json={})

    def ended() -> dict[int, dict]:  # the capture follower writes a capture once its end is known
        return {c["id"]: c for c in client.get(f"/api/subjects/{sid}/captures").json()
                if c["ended_ns"] is not None}

    wait_for(lambda: set(ids.values()) <= set(ended()), 30, step=0.05)
    caps = ended()
    client.app.state.recorder.flush(10)
    # a frame the pedal could not write (a host that read nothing for longer than the pty holds: the
    # device's own frames_dropped) never reached the station; every frame that did is recorded
    device_dropped = pedal.command()["frames_dropped"] - dropped_before
    gaps = 0
    for d, cap_id in ids.items():
        cap = caps[cap_id]
        with client.app.state.sessionmaker() as s:
            samples = read_samples(s, capture_id=cap_id)
            t, seq = samples["t_ns"], samples["seq"]
        window_s = (cap["ended_ns"] - cap["started_ns"]) / 1e9
        assert window_s >= hold
        # tagged by arrival on the server clock: only frames inside the capture's window, in order, and
        # every one the station received (a seq gap only where the device dropped frames unwritten). How
        # many the pedal sent in the window is the device's rate, not the recording's: `make bench`'s
        assert t[0] >= cap["started_ns"] and t[-1] <= cap["ended_ns"], d
        assert len(seq) > 1 and np.all(np.diff(seq) >= 1), d
        gaps += int(np.sum(np.diff(seq) - 1))
    assert gaps <= device_dropped, f"{gaps} frames missing from the captures; the pedal dropped {device_dropped}"

    r = as_role(client, "experimenter", "fitter").post(f"/api/subjects/{sid}/mapping/fit",
                                                       json={"method": "statics"})
    assert r.status_code == 201, r.text
    fit = r.json()
    # one movement per direction: nothing to hold out, so the only table is the training score, labelled so
    assert {a["evaluation"] for a in fit["accuracy"]} == {"training"}
    assert fit["total_accuracy"] is None and fit["rate_hz"] == 50.0
    # the activation is audited as the one who asked (issue #8, finding 9)
    audit = as_role(client, "admin").get("/api/audit", params={"table": "mapping_models", "row_id": fit["model_id"]}).json()
    assert [(e["who"], e["field"], e["new_value"]) for e in audit] == [
        ("fitter", None, "statics"), ("fitter", "active", "True")]
    rows = {a["direction"]: a for a in fit["accuracy"]}
    assert set(SINGLES) <= set(rows)
    # pure single-axis wrenches through the mechanics model: statics recovers each push on its own axis,
    # and the zero regions (min-max of the other axes' noise) silence the rest (Table 5 criterion)
    for d in SINGLES:
        assert rows[d]["n_samples"] > 0
        assert rows[d]["accuracy"] >= 0.9, (d, rows[d])
    assert fit["active"] is True
    # the loop drives with the model just fitted, named by its id
    fitted = f"statics (model {fit['model_id']})"
    wait_for(lambda: client.get("/api/teleop/state").json()["snapshot"]["mapping"] == fitted, 30)

    r = client.post(f"/api/subjects/{sid}/mapping/fit", json={"method": "ica_global"})
    assert r.status_code == 422 and "unknown method" in r.json()["detail"]


def test_a_recorded_trial_runs_on_the_loop_records_every_tick_and_an_experimenter_stop_interrupts_it(client):
    loop = type(client.app.state.station.teleop).__name__
    assert loop == ("TeleopProcess" if client.app.state.settings.control_process else "Teleop")
    client.put("/api/teleop/interface", json={"interface": "buttons"})
    sid = _subject(client)
    trial = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                            "phase": "practice"})
    assert trial.status_code == 201, trial.text
    tid = trial.json()["id"]
    client.put("/api/virtual/buttons", json={"mask": 0})
    snapshot = client_snapshot(client)
    before = snapshot()  # the loop counts its ticks: before the run, within it and after it bound the rows
    assert before["run"] is None
    r = client.post(f"/api/trials/{tid}/run", json={})
    assert r.status_code == 200, r.text
    again = client.post(f"/api/trials/{tid}/run", json={})
    assert again.status_code == 409
    started = snapshot()
    assert started["run"]["trial_id"] == tid
    x0 = started["tcp_mm"][0]
    # right: +x at the selected speed level, held (across a loaded host's stale stops) for 10 mm
    snap = hold_until(snapshot, *buttons(client, 0b1000), lambda s: s["tcp_mm"][0] - x0 > 10)
    assert snap["run"]["task"] == "peg" and snap["run"]["trial_id"] == tid
    client.put("/api/virtual/buttons", json={"mask": 0})
    stop = client.post("/api/teleop/stop")
    assert stop.status_code == 200
    wait_for(lambda: client.get(f"/api/trials/{tid}").json()["status"] != "running", 30)
    rec = client.get(f"/api/trials/{tid}").json()
    assert rec["status"] == "interrupted" and "experimenter" in rec["interrupted_reason"]
    after = snapshot()
    assert after["run"] is None
    n = _samples(client, trial_id=tid)
    # every tick between two snapshots inside the run is a row; no row comes from a tick outside it
    assert snap["ticks"] - started["ticks"] <= n <= after["ticks"] - before["ticks"], (
        f"every control tick of the trial is recorded: {n} rows, ticks {before['ticks']}, {started['ticks']}, "
        f"{snap['ticks']}, {after['ticks']}")
    factory = client.app.state.sessionmaker
    with factory() as s:
        samples = read_samples(s, trial_id=tid)
        joints = np.column_stack([samples[f"j{i}"] for i in range(1, 7)])
    lo = np.radians([-165, -110, -110, -160, -120, -400])  # SPEC §2
    hi = np.radians([165, 110, 70, 160, 120, 400])
    assert np.all(joints >= lo) and np.all(joints <= hi), "joint limits hold in every recorded tick"
    assert client.post("/api/teleop/stop").status_code == 409


def test_estop_stops_the_arm_within_a_tick_and_it_moves_again_only_from_neutral(client):
    client.put("/api/teleop/interface", json={"interface": "buttons"})
    hold_until(client_snapshot(client), *buttons(client, 0b0001), lambda s: s["command"][1] > 0)  # forward
    assert client.post("/api/teleop/estop").status_code == 200
    wait_for(lambda: client.get("/api/teleop/state").json()["snapshot"]["safety"]["estop"], 1)
    s1 = client.get("/api/teleop/state").json()["snapshot"]
    assert s1["command"] == [0.0, 0.0, 0.0, 0.0]  # the command is zero from the tick that took the e-stop
    # the arm's feedback shows the stop a cycle later (the controller was already moving to the target sent
    # before it); from then on the joints stay where they are: no lagging move is finished (exactly, but for
    # the rounding of an EGM arm's joints to the wire's degrees and back, far below the IRB120's 0.01 mm
    # repeatability, SPEC §2)
    wait_for(lambda: np.allclose(client.get("/api/teleop/state").json()["snapshot"]["tcp_velocity_mm_s"], 0.0,
                                 atol=1e-6), 1)
    s1 = client.get("/api/teleop/state").json()["snapshot"]
    time.sleep(0.2)
    s2 = client.get("/api/teleop/state").json()["snapshot"]
    assert np.allclose(s2["tcp_mm"], s1["tcp_mm"], atol=1e-9), "still under e-stop"
    client.post("/api/teleop/estop/reset")
    time.sleep(0.2)
    s3 = client.get("/api/teleop/state").json()["snapshot"]
    assert s3["command"] == [0.0, 0.0, 0.0, 0.0], "the button is still held: no motion until neutral"
    client.put("/api/virtual/buttons", json={"mask": 0})
    wait_for(lambda: not client.get("/api/teleop/state").json()["snapshot"]["safety"]["stopped"], 5)
    hold_until(client_snapshot(client), *buttons(client, 0b0001), lambda s: s["command"][1] > 0)
    events = [e["kind"] for e in client.get("/api/teleop/events").json()]
    assert "safety_stop" in events and "safety_resume" in events


def test_a_lost_pedal_link_stops_the_arm_and_the_event_is_recorded(client):
    client.put("/api/teleop/interface", json={"interface": "pedal"})
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 10)  # a push is from the tare
    hold_until(client_snapshot(client), *foot(client, fx=8.0), lambda s: s["command"][0] > 0)
    client.post("/api/virtual/pedal/unplug")
    wait_for(lambda: client.get("/api/teleop/state").json()["snapshot"]["command"][0] == 0, 1)
    reasons = client.get("/api/teleop/state").json()["snapshot"]["safety"]["reasons"]
    assert "link_lost" in reasons or "stale" in reasons
    client.app.state.recorder.flush(5)
    ev = client.get("/api/events").json()
    assert any(e["type"] == "safety_stop" for e in ev)
    client.post("/api/virtual/pedal/replug")
    client.put("/api/virtual/foot", json={})
    # as found for the next test: the link back and the arm free again from the neutral foot (SPEC §9)
    wait_for(lambda: client.get("/api/health").json()["link"]["connected"], 15)
    wait_for(lambda: not client.get("/api/teleop/state").json()["snapshot"]["safety"]["stopped"], 15)


def test_while_a_trial_runs_its_interface_mapping_tare_and_level_stay_fixed_and_the_study_api_ends_it(client):
    sid = _subject(client)
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "buttons",
                                                          "phase": "practice"}).json()["id"]
    assert client.post(f"/api/trials/{tid}/run", json={"wire_path": "w120x70"}).status_code == 200
    assert client.get("/api/teleop/state").json()["snapshot"]["run"]["task"] == "wire"
    assert client.put("/api/teleop/interface", json={"interface": "pedal"}).status_code == 409
    assert client.put("/api/teleop/button-level", json={"level": 2}).status_code == 409
    assert client.post("/api/pedal/tare").status_code == 409
    other = client.post(f"/api/subjects/{sid}/mapping/fit", json={"method": "statics"})
    assert other.status_code == 409  # no captures yet: refused before anything changes
    # the experimenter ends the trial through the study API: the loop's run stops with it, and the
    # record is what the experimenter said (the run writes no result of its own)
    done = client.post(f"/api/trials/{tid}/finish", json={"outcome": "failed"})
    assert done.status_code == 200 and done.json()["status"] == "failed"
    wait_for(lambda: client.get("/api/teleop/state").json()["snapshot"]["run"] is None, 2)
    client.app.state.recorder.flush(5)
    assert client.get(f"/api/trials/{tid}").json()["status"] == "failed"
    assert client.put("/api/teleop/button-level", json={"level": 2}).status_code == 200
