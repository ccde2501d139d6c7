"""A run's result written into its trial: the conductor's count is never overwritten by the simulation's,
and a trial the station died under keeps what the loop recorded live (issue #8, findings 1, 2 and 5)."""

from __future__ import annotations

import time

from sqlalchemy import select

from app.db import records
from app.db.migrate import mark_interrupted_trials
from app.db.models import AuditLog, Event, Trial
from app.db.records import record_run_result
from app.teleop import RunResult, RunSpec


def _press(session_factory, trial_id: int, n: int) -> None:
    with session_factory() as s:
        for _ in range(n):
            records.record_person_event(s, type="wrong_movement", source="experimenter", subject_id=None,
                                        trial_id=trial_id, text=None, payload=None, idempotency_key=None)


def _peg_result(trial_id: int, *, hits: int, success: bool) -> RunResult:
    now = time.monotonic_ns()
    wrong = [{"kind": "board", "body": "plate", "t_ns": now - 1000 * k, "t_s": 1.0, "clock_s": 0.5}
             for k in range(hits)]
    return RunResult(spec=RunSpec(task="peg", interface="buttons", trial_id=trial_id), status="completed",
                     result={"success": success, "completion_time_s": None, "wrong_hits": wrong,
                             "n_wrong_hits": hits}, started_ns=now - 10**9, ended_ns=now, path_length_mm=12.5,
                     trial_id=trial_id)


def test_the_loops_result_keeps_the_conductors_count_beside_the_simulations(session_factory, subject_id,
                                                                            make_trial) -> None:
    tid = make_trial(subject_id)
    _press(session_factory, tid, 1)
    with session_factory() as s:
        record_run_result(s, tid, _peg_result(tid, hits=0, success=True))
    with session_factory() as s:
        trial = s.get(Trial, tid)
        assert (trial.status, trial.wrong_movements, trial.sim_wrong_hits) == ("completed", 1, 0)
        # no audit row says the conductor's count was replaced
        changed = s.scalars(select(AuditLog).where(AuditLog.table_name == "trials", AuditLog.row_id == tid,
                                                   AuditLog.field == "wrong_movements")).all()
        assert changed == []
        result_events = s.scalars(select(Event).where(Event.trial_id == tid, Event.type == "run_result")).all()
        assert len(result_events) == 1 and result_events[0].subject_id == subject_id


def test_a_trial_the_station_died_under_keeps_the_live_wrong_hits(session_factory, subject_id, make_trial) -> None:
    tid = make_trial(subject_id)
    _press(session_factory, tid, 2)
    with session_factory() as s:
        for k in range(3):  # what the loop wrote as the hits happened, before the crash
            records.create_event(s, type="wrong_hit", source="station", t_ns=time.monotonic_ns() + k,
                                 trial_id=tid, payload={"body": "plate"}, task_clock_s=1.0 + k)
        s.commit()
        assert all(e.subject_id == subject_id for e in s.scalars(select(Event).where(Event.trial_id == tid)))
    assert mark_interrupted_trials(session_factory, "the station stopped") == 1
    with session_factory() as s:
        trial = s.get(Trial, tid)
        assert (trial.status, trial.wrong_movements, trial.sim_wrong_hits) == ("interrupted", 2, 3)
