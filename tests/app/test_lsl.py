"""Lab Streaming Layer on loopback: the station's four outlets read with real pylsl inlets.

Real parts: the station's lifespan with STATION_LSL=true, the virtual pedal and button box behind ptys,
the control loop, the recorder on SQLite, and liblsl (bundled in the pylsl wheel) between outlet and inlet.
Each stream is held against what the records kept of the same moments.
"""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pylsl
import pytest
from sqlalchemy import select

from app.db.blocks import read_samples
from app.db.models import Event
from app.settings import Settings
from tests.app.conftest import free_port, wait_for
from tests.signin import as_role


@pytest.fixture
def station_settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", viser_port=0, lsl=True, port=free_port(), _env_file=None)


def _inlets(port: int) -> dict[str, object]:
    host = socket.gethostname()
    out = {}
    for name in ("station-pedal", "station-command", "station-tool", "station-markers"):
        found = pylsl.resolve_byprop("source_id", f"{name}@{host}:{port}", timeout=10)
        assert len(found) == 1, f"{name}: {len(found)} streams"
        inlet = pylsl.StreamInlet(found[0], max_buflen=120)
        inlet.open_stream(timeout=10)
        out[name] = inlet
    return out


class _Collector:
    """Pulls every inlet on a thread of its own, as LabRecorder does, so no inlet buffer overflows however
    slowly the test runs on a loaded machine."""

    def __init__(self, inlets: dict[str, object]) -> None:
        self.inlets = inlets
        self.data: dict[str, list] = {name: [] for name in inlets}
        self.stamps: dict[str, list] = {name: [] for name in inlets}
        self.last_s = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for name, inlet in self.inlets.items():
                chunk, ts = inlet.pull_chunk(timeout=0.0, max_samples=100_000)
                if ts:
                    self.data[name].extend(chunk)
                    self.stamps[name].extend(ts)
                    if name == "station-markers":
                        self.last_s = time.monotonic()
            time.sleep(0.02)

    def finish(self, quiet_s: float = 1.5) -> dict[str, tuple[list, np.ndarray]]:
        """Everything, once the markers have been quiet for quiet_s (they are held 0.5 s)."""
        time.sleep(quiet_s)
        wait_for(lambda: time.monotonic() - self.last_s > quiet_s, 60, step=0.05)
        self._stop.set()
        self._thread.join(5)
        return {n: (self.data[n], np.asarray(self.stamps[n], dtype=np.float64)) for n in self.inlets}


def test_every_stream_matches_the_records(client) -> None:
    settings = client.app.state.settings
    inlets = _inlets(settings.port)
    collector = _Collector(inlets)
    info = inlets["station-pedal"].info()
    assert info.nominal_srate() == settings.pedal_rate_hz and info.channel_count() == 8
    assert inlets["station-command"].info().nominal_srate() == settings.control_rate_hz
    assert inlets["station-markers"].info().channel_format() == pylsl.cf_string

    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 10)
    study = client.post("/api/studies", json={"name": f"lsl {time.monotonic_ns()}"}).json()
    sid = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "L01", "sex": "male"}).json()["id"]
    # a pedal capture: every frame inside its window is recorded, and is on the pedal stream
    cap = client.post(f"/api/subjects/{sid}/captures", json={"interface": "pedal", "direction": "rest",
                                                             "repetition": 1}).json()
    time.sleep(0.5)
    assert client.post(f"/api/captures/{cap['id']}/finish", json={"status": "completed"}).status_code == 200
    # a button trial with an eye check and a wrong movement, stopped by the experimenter
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                           "phase": "practice"}).json()["id"]
    client.put("/api/virtual/buttons", json={"mask": 0})
    assert client.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    client.put("/api/virtual/buttons", json={"mask": 0b1000})
    time.sleep(0.4)
    observer = as_role(client, "observer", "obs")
    for kind in ("eye_check_start", "eye_check_stop"):
        r = observer.post("/api/events", json={"type": kind, "trial_id": tid, "source": "observer"})
        assert r.status_code == 201, r.text
        time.sleep(0.1)
    r = client.post("/api/events", json={"type": "wrong_movement", "trial_id": tid})
    assert r.status_code == 201, r.text
    time.sleep(0.2)
    client.put("/api/virtual/buttons", json={"mask": 0})
    assert client.post("/api/teleop/stop").status_code == 200
    wait_for(lambda: client.get(f"/api/trials/{tid}").json()["status"] != "running", 5)
    time.sleep(0.3)
    client.app.state.recorder.flush(10)
    time.sleep(0.2)  # the push thread's 5 ms, with room for a loaded machine

    got = collector.finish()
    pedal, pedal_t = got["station-pedal"]
    command, command_t = got["station-command"]
    tool, tool_t = got["station-tool"]
    markers, marker_t = got["station-markers"]
    for name, t in (("pedal", pedal_t), ("command", command_t), ("tool", tool_t), ("markers", marker_t)):
        assert len(t) > 0, name
        assert np.all(np.diff(t) >= 0), f"{name}: timestamps go back"
    assert np.all(np.diff(command_t) > 0), "one control tick per timestamp"

    with client.app.state.sessionmaker() as db:
        cap_rows = read_samples(db, capture_id=cap["id"])
        trial_rows = read_samples(db, trial_id=tid)
        trial = client.get(f"/api/trials/{tid}").json()
        events = db.scalars(select(Event).where(Event.trial_id == tid).order_by(Event.t_ns, Event.id)).all()

    # pedal: the capture's frames are exactly the stream's samples stamped inside its window
    cap_ns = cap_rows["t_ns"]
    inside = (pedal_t >= cap_ns[0] / 1e9 - 1e-9) & (pedal_t <= cap_ns[-1] / 1e9 + 1e-9)
    assert int(inside.sum()) == len(cap_rows), (int(inside.sum()), len(cap_rows))
    assert np.allclose(pedal_t[inside], cap_ns / 1e9, atol=1e-6, rtol=0)
    f = np.asarray(pedal, dtype=np.float64)[inside]
    counts = np.column_stack([cap_rows[f"c{i}"] for i in range(1, 9)])
    expected = client.app.state.station.calibration.to_newtons(counts)
    assert np.allclose(f, expected, atol=1e-3), "the cells in newtons, float32 on the wire"

    # command and tool: one sample per recorded tick of the trial, at the tick's time, with its values
    t_ns = trial_rows["t_ns"]
    inside = (command_t >= t_ns[0] / 1e9 - 1e-9) & (command_t <= t_ns[-1] / 1e9 + 1e-9)
    assert int(inside.sum()) == len(trial_rows) > 100
    assert np.allclose(command_t[inside], t_ns / 1e9, atol=1e-6, rtol=0)
    cmd = np.asarray(command, dtype=np.float64)[inside]
    assert np.allclose(cmd[:, 0], trial_rows["cmd_vx"], atol=1e-3)
    assert np.max(cmd[:, 0]) > 0, "the held button commanded +x"
    assert np.array_equal(tool_t, command_t)
    pose = np.asarray(tool, dtype=np.float64)[inside]
    assert np.allclose(pose[:, :3], np.column_stack([trial_rows["tool_x"], trial_rows["tool_y"],
                                                     trial_rows["tool_z"]]), atol=1e-3)

    # markers: the trial's start, each of its recorded events in time order with its id and time, its end
    ms = [json.loads(m[0]) for m in markers]
    mine = [(m, t) for m, t in zip(ms, marker_t, strict=True) if m.get("trial_id") == tid]
    names = [m["marker"] for m, _ in mine]
    assert names[0] == "trial_start" and mine[0][0]["subject_id"] == sid
    assert mine[0][1] == pytest.approx(trial["started_ns"] / 1e9, abs=1e-6)
    ends = [(m, t) for m, t in mine if m["marker"] == "trial_end"]
    assert len(ends) == 1 and ends[0][0]["status"] == trial["status"] == "interrupted"
    assert ends[0][1] == pytest.approx(trial["ended_ns"] / 1e9, abs=1e-6)
    event_markers = [(m, t) for m, t in mine if "event_id" in m]
    assert [m["event_id"] for m, _ in event_markers] == [e.id for e in events]
    assert [m["marker"] for m, _ in event_markers] == [e.type for e in events]
    assert np.allclose([t for _, t in event_markers], [e.t_ns / 1e9 for e in events], atol=1e-6)
    order = [n for n in names if n in ("eye_check_start", "eye_check_stop", "wrong_movement", "trial_end")]
    assert order == ["eye_check_start", "eye_check_stop", "wrong_movement", "trial_end"]
    assert any(n.startswith("safety_") for n in names), "the gate's hold at the run's start is a marker"
