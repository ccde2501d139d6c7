"""Nothing lost when the loop is late: a recorded pedal trial keeps every pedal frame beside its ticks.

The loop maps only the newest frame on each tick, so a late tick skips frames; the record keeps every
frame the link received during the run (kind "frame") beside the per-tick rows (kind "tick"), and the
export says which is which (issue 12). A real station, for the loop in a thread and in a process.
"""

from __future__ import annotations

import csv
import io
import time
import zipfile

import numpy as np
import pyarrow.parquet as pq
import pytest

from app.db.blocks import count_samples, read_samples
from tests.app.conftest import wait_for
from tests.signin import as_role


@pytest.fixture
def station_settings(both_loops_settings):
    return both_loops_settings


def test_a_pedal_trial_keeps_every_frame_beside_its_ticks_and_the_export_says_which(client) -> None:
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    study = client.post("/api/studies", json={"name": f"frames {time.monotonic_ns()}"})
    assert study.status_code == 201, study.text
    sid = client.post(f"/api/studies/{study.json()['id']}/subjects", json={"code": "S01", "sex": "male"}).json()["id"]
    tid = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "pedal",
                                                          "phase": "practice"}).json()["id"]
    lost_before = client.get("/api/health").json()["link"]["lost"]
    assert client.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    client.put("/api/virtual/foot", json={"fx": 6.0})
    time.sleep(1.5)
    client.put("/api/virtual/foot", json={})
    assert client.post("/api/teleop/stop").status_code == 200
    wait_for(lambda: client.get(f"/api/trials/{tid}").json()["status"] != "running", 3)
    lost = client.get("/api/health").json()["link"]["lost"] - lost_before
    time.sleep(0.2)
    client.app.state.recorder.flush(10)
    with client.app.state.sessionmaker() as s:
        ticks = read_samples(s, trial_id=tid)
        frames = read_samples(s, trial_id=tid, kind="frame")
        assert count_samples(s, trial_id=tid) == len(ticks)
        assert count_samples(s, trial_id=tid, kind="frame") == len(frames)
    # how many depends on this machine's load (1.5 s of 1 kHz at best); what matters is that none is lost
    assert len(ticks) > 100 and len(frames) > 100
    assert len(frames) >= len(set(ticks["seq"][ticks["seq"] >= 0])) - 1, "at least every frame a tick mapped"
    # every frame the link received during the run, whatever the loop mapped: the only gaps in seq are
    # frames the link itself counted lost (a pty overflows when this machine stalls its reader for long)
    assert np.all(np.diff(frames["seq"]) >= 1), "in order, each once"
    assert int(frames["seq"][-1] - frames["seq"][0] + 1) - len(frames) <= lost, "none lost but the link's"
    assert set(ticks["seq"][ticks["seq"] >= 0]) <= set(frames["seq"]) | {frames["seq"][0] - 1}, \
        "each frame a tick mapped is among the kept frames"
    # the run's frames: from its start to its end, give or take the hand-over of the run's start and end
    # events (bounded here by the stale-input limit, 100 ms, SPEC §9)
    assert frames["t_ns"][0] >= ticks["t_ns"][0] - 100_000_000
    assert frames["t_ns"][-1] <= ticks["t_ns"][-1] + 100_000_000
    assert np.all(np.isnan(frames["cmd_vx"])) and not np.any(np.isnan(frames["c1"])), \
        "frames hold what the pedal sent (counts, tared N), no command"

    admin = as_role(client, "admin")
    r = admin.get("/api/export/all.zip")
    assert r.status_code == 200, r.text
    with zipfile.ZipFile(io.BytesIO(r.content)) as z:
        names = set(z.namelist())
        assert f"samples/trial_{tid}.parquet" in names and f"samples/trial_{tid}_frames.parquet" in names
        tick_file = pq.read_table(io.BytesIO(z.read(f"samples/trial_{tid}.parquet")))
        frame_file = pq.read_table(io.BytesIO(z.read(f"samples/trial_{tid}_frames.parquet")))
        codebook = list(csv.DictReader(io.StringIO(z.read("codebook.csv").decode("utf-8"))))
    assert set(tick_file.column("kind").to_pylist()) == {"tick"} and tick_file.num_rows == len(ticks)
    assert set(frame_file.column("kind").to_pylist()) == {"frame"} and frame_file.num_rows == len(frames)
    kind_rows = [row for row in codebook if "kind" in row.values()]
    assert kind_rows and any("frame" in " ".join(row.values()) for row in kind_rows), "the codebook explains kind"
