"""A trial on a disk that fills (issue 23, finding 2): the whole station with its data folder on a tmpfs of
its own, a trial recording on the loop, the disk filled to ENOSPC by another file, then freed.

Done when "a subject run through a trial on a disk that fills mid-trial ends with an interrupted trial,
the reason, and every sample either stored, spooled, or counted as lost in the trial's record; none is
lost silently", and no request answers 500 meanwhile.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.db.blocks import read_samples
from app.main import create_app
from app.settings import Settings
from tests.app.conftest import wait_for
from tests.app.test_recorded_runs import _subject
from tests.hold import client_snapshot
from tests.signin import station_client
from tests.small_disk import fill, small_disk

pytestmark = pytest.mark.integration  # a station on a tmpfs it fills

HANG_GUARD_S = 60  # not a bound on how fast: the station notices at its next block write (SPEC: 100 ms)


def test_a_trial_on_a_disk_that_fills_is_interrupted_with_the_reason_and_keeps_every_sample(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", 48) as disk:
        data = disk / "data"
        settings = Settings(data_dir=data, viser_port=0, min_free_mb=2, _env_file=None)
        with station_client(create_app(settings)) as c:
            app = c.app
            wait_for(lambda: c.get("/api/health").json()["link"]["connected"], HANG_GUARD_S)
            sid = _subject(c)
            tid = c.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                             "phase": "practice"}).json()["id"]
            snapshot = client_snapshot(c)
            before = snapshot()
            assert c.post(f"/api/trials/{tid}/run", json={}).status_code == 200
            teleop, recorder = app.state.station.teleop, app.state.recorder
            wait_for(lambda: recorder.stats().batches >= 3, HANG_GUARD_S)
            started = snapshot()
            filled_ns = time.monotonic_ns()
            filler = fill(disk)
            during = snapshot()
            # the station notices at its next write it cannot make, and stops the run (the arm with it)
            wait_for(lambda: recorder.stats().database_lost, HANG_GUARD_S)
            wait_for(lambda: not (teleop.snapshot() or {}).get("run"), HANG_GUARD_S)  # the run stops
            health = c.get("/api/health").json()
            assert health["status"] == "degraded" and health["database"]["loss"] == "disk full", health
            assert any("disk full" in r for r in health["reasons"]), health["reasons"]
            # a write answers 507 with a message, never a bare 500; a new trial does not start
            note = c.post("/api/events", json={"type": "note", "trial_id": tid, "text": "the disk is full"})
            assert note.status_code == 507 and "full" in note.json()["detail"], note.text
            refused = c.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                                 "phase": "practice"})
            assert refused.status_code == 507, refused.text
            assert c.get(f"/api/trials/{tid}").status_code == 200  # reads still answer
            kept = recorder.stats()
            assert kept.kept > 0 and kept.dropped == 0  # the spool is on the full disk too: memory holds them
            filler.unlink()  # the experimenter frees space
            wait_for(lambda: not recorder.stats().database_lost, HANG_GUARD_S)
            after = snapshot()
            trial = c.get(f"/api/trials/{tid}").json()
            assert trial["status"] == "interrupted", trial
            assert trial["interrupted_reason"].startswith("disk full: ")
            assert f"MB free on {data}" in trial["interrupted_reason"], trial["interrupted_reason"]
            stats = recorder.stats()
            assert (stats.dropped, stats.rejected, stats.kept, stats.spooled, stats.held, stats.samples_lost) == (
                0, 0, 0, 0, 0, 0), stats
            assert recorder.flush(10)
            with app.state.sessionmaker() as s:
                t_ns = read_samples(s, trial_id=tid)["t_ns"]
            assert c.get("/api/health").json()["status"] == "ok"
        # every tick of the run is a row: those of the full disk came back from memory
        n = len(t_ns)
        assert len(set(t_ns.tolist())) == n
        assert int(t_ns.max()) > filled_ns
        if during["run"] is not None:
            assert n >= during["ticks"] - started["ticks"]
        assert n <= after["ticks"] - before["ticks"]
