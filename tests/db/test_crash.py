"""A process killed with SIGKILL keeps everything it committed; on restart its trial is marked interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from sqlalchemy import func, select

from app.db.migrate import mark_interrupted_trials
from app.db.models import AuditLog, Event, SampleRow, Trial

CHILD = Path(__file__).with_name("crash_child.py")


def test_sigkill_loses_nothing_committed_and_restart_marks_the_trial(db_url, session_factory) -> None:
    child = subprocess.Popen([sys.executable, str(CHILD), db_url], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        line = child.stdout.readline()
        assert line, f"child died: {child.stderr.read()}"
        ready = json.loads(line)
        time.sleep(0.2)  # let it commit a few more batches, so the kill lands mid-recording
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL

    with session_factory() as session:
        trial = session.get(Trial, ready["trial_id"])
        assert trial.status == "running"
        assert trial.wrong_movements == 1 and trial.eye_checks_count == 1  # committed with their events
        types = session.scalars(select(Event.type).where(Event.trial_id == trial.id).order_by(Event.id)).all()
        assert types == ["eye_check_start", "wrong_movement", "collision_start"]
        assert session.get(Event, ready["event_id"]) is not None
        n_samples = session.scalar(select(func.count()).select_from(SampleRow).where(SampleRow.trial_id == trial.id))
        assert n_samples >= ready["samples"]
        first = session.scalars(select(SampleRow).order_by(SampleRow.seq).limit(1)).one()
        assert first.n1 == -0.5 and first.c1 is None

    assert mark_interrupted_trials(session_factory, "station restarted after a crash") == 1
    assert mark_interrupted_trials(session_factory, "second start") == 0  # idempotent
    with session_factory() as session:
        trial = session.get(Trial, ready["trial_id"])
        assert (trial.status, trial.interrupted_reason) == ("interrupted", "station restarted after a crash")
        assert trial.ended_at is not None
        entry = session.scalars(select(AuditLog).where(AuditLog.table_name == "trials", AuditLog.field == "status",
                                                       AuditLog.new_value == "interrupted")).one()
        assert (entry.row_id, entry.old_value, entry.reason) == (trial.id, "running",
                                                                 "station restarted after a crash")
