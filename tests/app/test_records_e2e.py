"""Issue #8 through the running station: what a run measures ends up on its trial, whatever ends it.

A real station (virtual pedal and button box behind ptys, pybullet, the recorder on a SQLite file): the
conductor presses wrong movements while the simulation detects the pin's wrong hits; the trial is ended
by hand; both counts, the layout, the events' context and every tick's input and command are recorded.
"""

from __future__ import annotations

import datetime as dt
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.control.buttons import DOWN, RIGHT
from app.db.blocks import read_samples
from app.db.models import Event
from app.settings import Settings
from tests.app.conftest import as_found, started, wait_for
from tests.hold import buttons, client_snapshot, foot, hold_until
from tests.signin import as_role

pytestmark = pytest.mark.integration  # one station for the module

TINY = Path(__file__).resolve().parents[2] / "experiments" / "tiny.json"


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[TestClient]:
    """One station for the module (each test makes its own subject and trials, and ends every run it
    starts): the tiny study (practice 5 s), so a practice runs to its end within the test, with the board
    plate counted as a wrong area too (Fig. A12's reading, an option of the definition): the pin is driven
    into the plate between two holes for a wrong hit the simulation sees."""
    folder = tmp_path_factory.mktemp("e2e")
    definition = json.loads(TINY.read_text())
    definition["tasks"]["peg"]["wrong_areas"] = ["peg_side", "board"]
    study = folder / "tiny_plate_wrong.json"
    study.write_text(json.dumps(definition))
    yield from started(Settings(data_dir=folder / "data", viser_port=0, study_file=study, _env_file=None))


@pytest.fixture
def client(station: TestClient) -> TestClient:
    return as_found(station)


def _subject(client) -> int:
    study = client.post("/api/studies", json={"name": f"e2e {time.monotonic_ns()}"}).json()
    return client.post(f"/api/studies/{study['id']}/subjects", json={"code": "E2E", "sex": "male"}).json()["id"]


def _rows(client, model, *where):
    client.app.state.recorder.flush(10)
    with client.app.state.sessionmaker() as s:
        return s.scalars(select(model).where(*where).order_by(model.id)).all()


def _samples(client, **which) -> np.ndarray:
    """The samples of one trial or capture, as app/db/blocks.py read_samples returns them (NaN: empty)."""
    client.app.state.recorder.flush(10)
    with client.app.state.sessionmaker() as s:
        return read_samples(s, **which)


def _live(client) -> dict:
    return client.get("/api/teleop/state").json()["snapshot"]


def _hold(client, mask: int, done, timeout: float) -> None:
    """Hold buttons until ``done()``, across a loaded host's safety stops, then let go."""
    press, release = buttons(client, mask)
    try:
        hold_until(client_snapshot(client), press, release, lambda _: done(), timeout=timeout)
    finally:
        release()


def _drive_into_the_board(client) -> None:
    """Buttons: 30 mm right (between two holes, pitch 60 mm), then down until the pin hits the plate,
    a wrong hit the simulation sees. Ended on the arm's state, not the clock."""
    x0 = _live(client)["tcp_mm"][0]
    _hold(client, RIGHT, lambda: _live(client)["tcp_mm"][0] >= x0 + 30, 30)
    _hold(client, DOWN, lambda: (_live(client)["run"] or {}).get("wrong_hits", 0) >= 1, 60)


def test_a_hand_finished_peg_trial_keeps_both_wrong_counts_its_layout_and_every_button_tick(client):
    sid = _subject(client)
    assert client.put("/api/teleop/button-level", json={"level": 2}).status_code == 200  # 50 mm/s (SPEC §2)
    trial = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                            "phase": "task", "arrangement_index": 1})
    assert trial.status_code == 201, trial.text
    tid = trial.json()["id"]
    client.put("/api/virtual/buttons", json={"mask": 0})
    assert client.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    # the conductor's button, twice (A3.4.1 (2))
    for _ in range(2):
        assert client.post("/api/events", json={"type": "wrong_movement", "subject_id": sid}).status_code == 201
    _drive_into_the_board(client)
    sim_hits = _live(client)["run"]["wrong_hits"]

    done = client.post(f"/api/trials/{tid}/finish", json={"outcome": "failed"})
    assert done.status_code == 200, done.text
    rec = done.json()
    # finding 1 and 2: both counts, neither writes the other, and the hand finish keeps the sim's
    assert rec["wrong_movements"] == 2
    assert rec["sim_wrong_hits"] is not None and rec["sim_wrong_hits"] >= sim_hits >= 1
    # finding 3: the layout
    assert (rec["arrangement_index"], rec["tool"]) == (1, "pin")

    events = _rows(client, Event, Event.trial_id == tid)
    hits = [e for e in events if e.type == "wrong_hit"]
    assert len(hits) == rec["sim_wrong_hits"]
    ran = [r for r in client.get("/api/teleop/results").json() if r["trial_id"] == tid]
    assert len(ran) == 1 and ran[0]["status"] == "stopped", "the run's result names its trial"
    results = [e for e in events if e.type == "run_result"]
    assert len(results) == 1 and results[0].payload["result"]["n_wrong_hits"] == rec["sim_wrong_hits"]
    # finding 5: every event has its subject, trial, and the moment it happened on both clocks
    started_at = dt.datetime.fromisoformat(rec["started_at"])
    ended_at = dt.datetime.fromisoformat(rec["ended_at"])
    for e in events:
        assert e.subject_id == sid and e.trial_id == tid, e.type
        assert rec["started_ns"] <= e.t_ns <= rec["ended_ns"], e.type
        assert started_at <= e.at <= ended_at + dt.timedelta(milliseconds=5), e.type
    for hit in hits:
        assert hit.task_clock_s is not None
        # UTC and monotonic time of the hit agree with the trial's own pair (within a tick and a write)
        offset_s = (hit.t_ns - rec["started_ns"]) / 1e9
        assert abs((hit.at - started_at).total_seconds() - offset_s) < 0.05

    # finding 4: per tick, what drove the arm and what was sent
    samples = _samples(client, trial_id=tid)
    assert len(samples) > 500
    assert not np.isnan(samples["buttons_mask"]).any() and np.all(samples["speed_level"] == 2)
    assert np.isnan(samples["signal_fx"]).all() and np.isnan(samples["c1"]).all(), "no pedal columns in a button trial"
    down = samples[samples["buttons_mask"] == DOWN]
    assert len(down), "the held DOWN button is in the samples"
    moving = down[down["cmd_vz"] != 0.0]
    assert len(moving) and np.all(moving["cmd_vz"] == -50.0), "the gated command: 50 mm/s down (level 2)"
    assert np.any(samples["cmd_vx"][samples["buttons_mask"] == RIGHT] == 50.0)
    assert np.all(np.diff(samples["t_ns"]) > 0), "in time order, one sample per tick"


def test_a_wire_trial_interrupted_by_hand_keeps_its_path_plates_and_pedal_ticks(client):
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    sid = _subject(client)
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "pedal",
                                                          "phase": "task"}).json()["id"]
    r = client.post(f"/api/trials/{tid}/run", json={"wire_path": "w120x70", "start_plate": "b"})
    assert r.status_code == 200, r.text
    # the run is on the loop and has recorded more ticks than the trial's rows are checked for below
    begun = _live(client)["ticks"]
    wait_for(lambda: _live(client).get("run") is not None and _live(client)["ticks"] - begun > 600, 60, step=0.05)
    hold_until(client_snapshot(client), *foot(client, fx=8.0), lambda s: s["command"][0] > 0)
    time.sleep(0.2)
    client.put("/api/virtual/foot", json={})
    # stopped by a second experimenter at the station: the record names that account
    out = as_role(client, "experimenter", "exp-2").post(f"/api/trials/{tid}/interrupt",
                                                        json={"reason": "subject sneezed"})
    assert out.status_code == 200, out.text
    rec = out.json()
    assert (rec["status"], rec["wire_path"], rec["start_plate"], rec["finish_plate"], rec["tool"]) == (
        "interrupted", "w120x70", "b", "a", "ring")
    assert rec["collisions_count"] is not None
    events = _rows(client, Event, Event.trial_id == tid, Event.type == "run_result")
    assert len(events) == 1 and events[0].payload["result"]["stopped_by"] == "exp-2"
    samples = _samples(client, trial_id=tid)
    assert len(samples) > 500
    for column in ("c1", "n1", "signal_fx"):
        assert not np.isnan(samples[column]).any(), column
    assert np.isnan(samples["buttons_mask"]).all()
    pushed = samples[samples["signal_fx"] > 4.0]  # the 8 N push to the right, through statics
    assert len(pushed) and np.any(pushed["cmd_vx"] > 0), "the push was sent to the arm as +x velocity"


def test_the_parquet_export_of_a_pedal_trial_holds_every_value_the_loop_recorded(client):
    """Issue 14: what the control loop handed to the recorder, read back from the route's Parquet file."""
    import io

    import pyarrow.parquet as pq

    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    recorder = client.app.state.recorder
    handed = []
    accept = recorder.record_sample

    def keep(sample):  # the station's hook calls the recorder's instance: every tick passes here
        handed.append(sample)
        return accept(sample)

    recorder.record_sample = keep
    sid = _subject(client)
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "pedal",
                                                          "phase": "task"}).json()["id"]
    assert client.post(f"/api/trials/{tid}/run", json={"wire_path": "w120x70"}).status_code == 200
    for push in ({"fx": 6.0}, {"fy": -5.0, "m": 0.2}, {}):
        client.put("/api/virtual/foot", json=push)
        time.sleep(0.4)
    assert client.post(f"/api/trials/{tid}/interrupt", json={"reason": "done"}).status_code == 200
    recorder.flush(10)
    ours = [s for s in handed if getattr(s, "trial_id", None) == tid]
    mine = sorted((s for s in ours if s.kind != "frame"), key=lambda s: (s.t_ns, s.seq))
    frames = sorted((s for s in ours if s.kind == "frame"), key=lambda s: (s.t_ns, s.seq))
    assert len(mine) > 100  # a second of ticks; the point is that each one is there as it was handed over
    # a recorded pedal trial also keeps every pedal frame the link received, apart from its ticks (issue 12)
    with client.app.state.sessionmaker() as db:
        kept = read_samples(db, trial_id=tid, kind="frame")
    assert kept["seq"].tolist() == [s.seq for s in frames] and len(frames) > 100
    r = as_role(client, "admin").get(f"/api/export/trials/{tid}/samples.parquet")  # the admin exports
    assert r.status_code == 200
    rows = pq.read_table(io.BytesIO(r.content)).to_pylist()
    assert len(rows) == len(mine)

    def f32(values) -> list[float]:
        return [float(np.float32(v)) for v in values]

    for row, s in zip(rows, mine, strict=True):
        assert (row["t_ns"], row["seq"], row["trial_id"]) == (s.t_ns, s.seq, tid)
        assert [row[f"c{i}"] for i in range(1, 9)] == [int(c) for c in s.counts]
        assert [row[f"n{i}"] for i in range(1, 9)] == f32(s.newtons)
        assert [row[c] for c in ("signal_fx", "signal_fy", "signal_fz", "signal_m")] == f32(s.signal)
        assert [row[c] for c in ("cmd_vx", "cmd_vy", "cmd_vz", "cmd_wz")] == f32(s.command)
        assert [row[c] for c in ("tool_x", "tool_y", "tool_z", "tool_yaw")] == f32(s.pose)
        assert [row[f"j{i}"] for i in range(1, 7)] == f32(s.joints)
        assert row["buttons_mask"] is None


def test_a_practice_ends_at_its_practice_time_with_a_countdown(client):
    sid = _subject(client)
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                          "phase": "practice"}).json()["id"]
    r = client.post(f"/api/trials/{tid}/run", json={})
    assert r.status_code == 200 and r.json()["duration_s"] == 5.0  # tiny.json practice_s
    first = _live(client)["run"]["remaining_s"]
    assert 0 < first <= 5.0
    # the countdown goes down as the loop runs (read again until the loop's clock has moved on)
    wait_for(lambda: (_live(client).get("run") or {"remaining_s": 0.0})["remaining_s"] < first, 30, step=0.02)
    wait_for(lambda: client.get(f"/api/trials/{tid}").json()["status"] != "running", 10, step=0.1)
    rec = client.get(f"/api/trials/{tid}").json()
    assert rec["status"] == "completed"
    # ended by the loop itself when its own clock reached the practice time, never before; how late a
    # loaded host lets that tick come is not the practice's length (7.8 s were seen under half the machine)
    result = next(e for e in client.get("/api/events", params={"trial_id": tid}).json() if e["type"] == "run_result")
    assert result["payload"]["result"]["stop_reason"] == "practice time over", result
    assert (result["t_ns"] - result["payload"]["started_ns"]) / 1e9 >= 5.0, result


def test_a_button_round_capture_records_the_boxs_frames(client):
    sid = _subject(client)
    client.put("/api/virtual/buttons", json={"mask": RIGHT})
    cap = client.post(f"/api/subjects/{sid}/captures", json={"interface": "buttons", "direction": "round",
                                                            "repetition": 1}).json()
    time.sleep(0.8)
    client.put("/api/virtual/buttons", json={"mask": 0})
    client.post(f"/api/captures/{cap['id']}/finish", json={"status": "completed"})
    # the follower writes a capture once its end is known
    wait_for(lambda: next(c for c in client.get(f"/api/subjects/{sid}/captures").json()
                          if c["id"] == cap["id"])["ended_ns"] is not None, 30, step=0.05)
    samples = _samples(client, capture_id=cap["id"])
    assert len(samples) > 50
    masks = set(samples["buttons_mask"].tolist())
    assert masks <= {0, RIGHT} and RIGHT in masks
    assert np.isnan(samples["c1"]).all()


def test_a_nan_sent_to_the_virtual_foot_is_a_422_not_a_reset_connection(client):
    r = client.put("/api/virtual/foot", content='{"fx": NaN}', headers={"content-type": "application/json"})
    assert r.status_code == 422 and "finite" in r.text
    assert client.get("/api/health").status_code == 200


def _export(client) -> dict[str, list[dict]]:
    """The zip's files by name: a CSV as its rows of text, a samples Parquet file as its rows of values."""
    import csv
    import io
    import zipfile

    import pyarrow.parquet as pq

    client.app.state.recorder.flush(10)
    r = as_role(client, "admin").get("/api/export/all.zip")  # the admin exports
    assert r.status_code == 200
    with zipfile.ZipFile(io.BytesIO(r.content)) as z:
        return {n.removesuffix(".csv"): list(csv.DictReader(io.StringIO(z.read(n).decode("utf-8"))))
                if n.endswith(".csv") else pq.read_table(io.BytesIO(z.read(n))).to_pylist()
                for n in z.namelist()}


def test_an_analyst_gets_every_a3_measure_of_each_trial_from_the_export_alone(client):
    """Done-when of issue #8: per trial, both wrong-movement counts, the layout, eye checks (count and
    duration), collisions (count and seconds), and per tick the input and the command, both interfaces."""
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    sid = _subject(client)
    client.put("/api/teleop/button-level", json={"level": 2})
    peg = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                          "phase": "task"}).json()["id"]
    client.post(f"/api/trials/{peg}/run", json={})
    client.post("/api/events", json={"type": "eye_check_start", "source": "observer"})
    client.post("/api/events", json={"type": "wrong_movement"})
    _drive_into_the_board(client)
    client.post("/api/events", json={"type": "eye_check_stop", "source": "observer"})
    client.post(f"/api/trials/{peg}/finish", json={"outcome": "failed"})

    wire = client.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "pedal",
                                                           "phase": "task"}).json()["id"]
    client.post(f"/api/trials/{wire}/run", json={"wire_path": "w120x90"})
    client.put("/api/virtual/foot", json={"fx": 8.0})
    time.sleep(0.8)
    client.put("/api/virtual/foot", json={})
    client.post(f"/api/trials/{wire}/finish", json={"outcome": "failed"})

    files = _export(client)
    trials = {int(t["id"]): t for t in files["trials"]}
    events = files["events"]
    codebook = {(r["file"], r["column"]) for r in files["codebook"]}
    for name, rows in files.items():
        if name != "codebook" and rows:
            file = "samples/*.parquet" if name.startswith("samples/") else f"{name}.csv"
            assert all((file, c) in codebook for c in rows[0]), name

    p = trials[peg]
    presses = [e for e in events if e["trial_id"] == str(peg) and e["type"] == "wrong_movement"]
    hits = [e for e in events if e["trial_id"] == str(peg) and e["type"] == "wrong_hit"]
    assert int(p["wrong_movements"]) == len(presses) == 1
    assert int(p["sim_wrong_hits"]) == len(hits) >= 1
    assert (p["tool"], p["arrangement_index"]) == ("pin", "0")
    starts = [e for e in events if e["trial_id"] == str(peg) and e["type"] == "eye_check_start"]
    stops = [e for e in events if e["trial_id"] == str(peg) and e["type"] == "eye_check_stop"]
    assert int(p["eye_checks_count"]) == len(starts) == 1
    # reproducible from the export: the look's duration is its stop minus its start on the one clock
    assert float(p["eye_checks_duration_s"]) == (int(stops[0]["t_ns"]) - int(starts[0]["t_ns"])) / 1e9

    w = trials[wire]
    assert (w["wire_path"], w["start_plate"], w["finish_plate"], w["tool"]) == ("w120x90", "a", "b", "ring")
    collisions = [e for e in events if e["trial_id"] == str(wire) and e["type"] == "collision"]
    assert int(w["collisions_count"]) == len(collisions)
    total = sum(float(json.loads(e["payload"])["duration_s"]) for e in collisions)
    assert abs(float(w["collisions_duration_s"]) - total) < 1e-9

    peg_ticks = files[f"samples/trial_{peg}.parquet"]
    wire_ticks = files[f"samples/trial_{wire}.parquet"]
    assert all(s["trial_id"] == peg for s in peg_ticks) and all(s["trial_id"] == wire for s in wire_ticks)
    assert peg_ticks and all(s["buttons_mask"] is not None and s["cmd_vz"] is not None for s in peg_ticks)
    assert any(s["cmd_vz"] < 0 for s in peg_ticks), "the DOWN button's command is in the ticks"
    assert wire_ticks and all(s["c1"] is not None and s["n1"] is not None and s["signal_fx"] is not None
                              and s["cmd_vx"] is not None for s in wire_ticks)
