"""The station's routes against a real station: virtual pedal and button box processes behind ptys."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hardware.pedal.geometry import DEFAULT_GEOMETRY
from tests.app.conftest import wait_for
from tests.signin import WS_BASE


@pytest.fixture
def client(shared_client_both_loops):
    """Every test here runs with the loop in a thread and in a process (app/loop.py's contract), on one
    station per loop kind: the tests read the station and leave it as they found it."""
    return shared_client_both_loops


def test_health_shows_the_connected_pedal_at_its_rate(client):
    wait_for(lambda: client.get("/api/health").json()["link"]["rate_hz"] > 900, 5)
    link = client.get("/api/health").json()["link"]
    assert link["connected"] is True
    assert link["device"]["kind"] == 1 and link["device"]["channels"] == 8
    assert 900 <= link["rate_hz"] <= 1100
    assert link["lost"] == 0 and link["crc_errors"] == 0 and link["decode_errors"] == 0
    assert set(link) >= {"connected", "port", "device", "frames", "lost", "crc_errors", "decode_errors",
                         "rate_hz"}


def test_pedal_at_rest_reads_the_preload_and_a_zero_wrench(client):
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    r = client.get("/api/pedal/latest").json()
    assert len(r["counts"]) == 8 and len(r["newtons"]) == 8
    # SPEC §4: 5.6 N on every guide cell at home
    assert np.allclose(r["newtons"][:6], DEFAULT_GEOMETRY.preload_n, atol=0.5)
    assert all(abs(v) < 0.5 for v in r["tared"])
    assert all(abs(r["wrench"][k]) < 0.5 for k in ("Fx", "Fy", "Fz"))
    assert r["mode"] == "elastic"
    # one frame's pose carries the cells' ADC noise (1.5 counts, ~0.09 N, on 0.2 N/mm guide springs):
    # sigma 0.24 mm in x and 0.33 mm in y, so 1 mm was a 3-sigma bound that failed one frame in ~400; 5 sigma
    assert abs(r["pose"]["x_mm"]) < 1.7 and abs(r["pose"]["y_mm"]) < 1.7


def test_a_push_to_the_right_reads_fx_positive_and_moves_the_pedal_right(client):
    wait_for(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 5)
    assert client.put("/api/virtual/foot", json={"fx": 8.0}).status_code == 200
    wait_for(lambda: client.get("/api/pedal/latest").json()["wrench"]["Fx"] > 6, 30)
    r = client.get("/api/pedal/latest").json()
    # elastic: the statics recover the applied 8 N; the pedal moves by about 8 / 0.71 mm (SPEC §4)
    assert abs(r["wrench"]["Fx"] - 8.0) < 0.6
    assert abs(r["wrench"]["Fy"]) < 0.6
    assert 8.0 / 0.71 * 0.8 < r["pose"]["x_mm"] < 8.0 / 0.71 * 1.2
    assert r["mode"] == "elastic"
    # far past the 20 mm workspace: isometric, the pose stops at the limit and the force keeps rising
    client.put("/api/virtual/foot", json={"fx": 30.0})
    wait_for(lambda: client.get("/api/pedal/latest").json()["mode"] == "isometric", 30)
    # x and y go solid at exactly 20 mm (SPEC §4); one frame's pose carries the other guides' ADC noise
    # (sigma 0.17 mm at the stop, 0.24 mm at rest: one frame in ~400 read past 20.5 and failed this), so the
    # mean of 16 frames is held to 5 sigma of a mean at the larger figure: 20 + 5 * 0.24 / 4
    frames: dict[int, dict] = {}
    while len(frames) < 16:
        r = client.get("/api/pedal/latest").json()
        frames[r["seq"]] = r
    assert all(f["mode"] == "isometric" for f in frames.values())
    assert np.mean([f["pose"]["x_mm"] for f in frames.values()]) <= 20.0 + 5 * 0.24 / 4
    assert abs(r["wrench"]["Fx"] - 30.0) < 1.5


def test_bad_foot_input_gets_a_clear_4xx(client):
    r = client.put("/api/virtual/foot", json={"fx": "hard"})
    assert r.status_code == 422 and "fx" in r.text
    r = client.put("/api/virtual/foot", json={"fx": 5000})
    assert r.status_code == 422
    r = client.put("/api/virtual/buttons", json={"mask": 64})
    assert r.status_code == 422
    r = client.post("/api/virtual/pedal/explode")
    assert r.status_code == 404 and "unplug" in r.json()["detail"]
    # the board: a JSON boolean for the wire (not "yes"), and on the default arm it is the controller's
    r = client.put("/api/virtual/board", json={"wire": "yes"})
    assert r.status_code == 422 and "wire" in r.text
    r = client.put("/api/virtual/board", json={"tap": 1})
    assert r.status_code == 409 and "STATION_BOARD_PORT=virtual" in r.json()["detail"]


def test_unplug_and_replug_through_the_api(client):
    assert client.post("/api/virtual/pedal/unplug").status_code == 200
    took = wait_for(lambda: not client.get("/api/health").json()["link"]["connected"], 1.0, step=0.01)
    assert took < 0.5
    r = client.get("/api/pedal/latest").json()
    assert r["fresh"] is False
    client.post("/api/virtual/pedal/replug")
    wait_for(lambda: client.get("/api/health").json()["link"]["connected"], 30)
    wait_for(lambda: client.get("/api/pedal/latest").json()["fresh"], 30)


def test_live_websocket_pushes_at_30_hz(client):
    """32 messages, paced at 30 Hz: they cannot come sooner than 31 periods after the connection opened, on
    this process's clock and on the pedal's own (its frame number counts milliseconds at the default 1 kHz),
    and each carries the pedal's latest frame, never an older one. How close to 30 Hz a loaded station
    stays is a performance target (SPEC §8), reported by `make bench` (bench_loop's `ws/s lv`)."""
    t0 = time.monotonic()
    with client.websocket_connect(WS_BASE + "/ws/live") as ws:
        messages = [ws.receive_json() for _ in range(32)]
    elapsed = time.monotonic() - t0
    first = messages[0]
    assert first["link"]["connected"] is True
    assert first["pedal"] is not None and len(first["pedal"]["counts"]) == 8
    assert elapsed >= 31 / 40, f"32 messages in {elapsed:.2f} s: faster than 30 Hz (40 Hz at most)"
    seqs = [m["pedal"]["seq"] for m in messages]
    assert np.all(np.diff(seqs) >= 0), f"an older frame after a newer one: {seqs}"
    assert seqs[-1] - seqs[0] >= 31 / 40 * 1000, f"{seqs[-1] - seqs[0]} pedal frames (ms) over 31 periods"


def test_buttons_box_is_linked_too(client):
    wait_for(lambda: (client.get("/api/health").json()["links"]["buttons"] or {}).get("connected"), 5)
    client.put("/api/virtual/buttons", json={"mask": 0b000011})
    h = client.get("/api/health").json()["links"]["buttons"]
    assert h["device"]["kind"] == 2
