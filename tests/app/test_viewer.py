"""The station's 3D view: a viser server in its own process, fed from the control loop at 30 Hz."""

from __future__ import annotations

import threading
import time

import pytest

from app.main import create_app
from app.settings import Settings
from tests.app.conftest import free_port, wait_for
from tests.hold import client_snapshot, foot, hold_until
from tests.signin import station_client
from tests.viz.conftest import Recorder, _run_client, robot_update_times

pytestmark = pytest.mark.integration  # a station with its 3D view


def test_the_view_shows_the_moving_robot(tmp_path):
    port = free_port()
    settings = Settings(data_dir=tmp_path / "data", viser_port=port, _env_file=None)
    with station_client(create_app(settings)) as client:
        wait_for(lambda: client.get("/api/health").json()["link"]["connected"], 15)
        rec = Recorder()
        deadline = time.monotonic() + 20  # the view process imports viser and starts its server
        while True:
            t = threading.Thread(target=_run_client, args=(f"ws://127.0.0.1:{port}", rec), daemon=True)
            t.start()
            if rec.replay_done.wait(3.0) or time.monotonic() > deadline:
                break
            rec.error.clear()
        assert rec.replay_done.is_set(), f"the station's viser view never answered: {rec.error}"
        names = {m.get("name") for m in rec.messages() if m.get("name")}
        assert any("pedal" in n for n in names) and any("peg" in n or "board" in n for n in names), names
        # the arm moves: joint updates stream out, for two seconds of 30 Hz at least (a push held across a
        # loaded host's stale-input stops, which hold the arm until the foot lets go); right, then left, then
        # right again, turning 100 mm short of the workspace's x walls (±250 mm) so the arm never runs into one
        # while a starved view process is slow to send
        n0 = len(rec.frames)
        enough = lambda: len(robot_update_times(rec.frames[n0:])) > 60  # noqa: E731
        deadline = time.monotonic() + 120
        push = 10.0
        while not enough():
            assert time.monotonic() < deadline, f"{len(robot_update_times(rec.frames[n0:]))} robot updates in 120 s"
            hold_until(client_snapshot(client), *foot(client, fx=push),
                       lambda s, push=push: enough() or s["tcp_mm"][0] * push / abs(push) > 150.0, timeout=60)
            push = -push
        client.put("/api/virtual/foot", json={})
        rec.stop.set()
        t.join(3)
    # SPEC §8's 30 Hz to the browser is a performance target: `make bench` (bench_loop) reports it under
    # load. What holds on any host: the robot moves in the view, and never faster than viser sends (60 Hz)
    times = robot_update_times(rec.frames[n0:])
    over_s = times[-1] - times[0]
    print(f"view: {len(times)} robot updates in {over_s:.2f} s")
    assert len(times) > 60
    assert (len(times) - 1) / over_s <= 60, f"{len(times)} robot updates in {over_s:.2f} s: faster than viser sends"
