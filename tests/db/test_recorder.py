"""The recorder: batched samples, events committed at once, drops counted instead of blocking, drain."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import func, select

from app.db.models import Event, SampleRow
from app.db.recorder import Recorder, RecorderConfig, SampleRecord


def _sample(trial_id: int | None, seq: int) -> SampleRecord:
    # Values chosen to exercise sign, fraction and magnitude; each column distinct so a swap shows.
    return SampleRecord(
        t_ns=1_000_000_000_000 + seq * 1_000_000, seq=seq, trial_id=trial_id,
        counts=tuple(512 + seq % 100 + k for k in range(8)),
        newtons=tuple(-1.5 + 0.125 * k + seq * 1e-3 for k in range(8)),
        command=(1.25, -2.5, 3.75, -0.0625),
        pose=(302.0, -1.5e-3, 445.125, -3.14159),
        joints=tuple(0.1 * k - 0.25 for k in range(6)),
    )


def _count(session_factory, model=SampleRow) -> int:
    with session_factory() as session:
        return session.scalar(select(func.count()).select_from(model))


def test_samples_are_written_exactly(session_factory, subject_id, make_trial) -> None:
    trial_id = make_trial(subject_id)
    sent = [_sample(trial_id, seq) for seq in range(2_500)]
    with Recorder(session_factory) as recorder:
        assert recorder.record_samples(sent) == len(sent)
        assert recorder.flush(10.0)
    stats = recorder.stats()
    assert (stats.written, stats.dropped, stats.rejected) == (len(sent), 0, 0)
    with session_factory() as session:
        rows = session.scalars(select(SampleRow).order_by(SampleRow.seq)).all()
    assert len(rows) == len(sent)
    for row, s in zip(rows, sent, strict=True):
        assert (row.trial_id, row.t_ns, row.seq) == (trial_id, s.t_ns, s.seq)
        assert [row.c1, row.c2, row.c3, row.c4, row.c5, row.c6, row.c7, row.c8] == list(s.counts)
        assert [row.n1, row.n2, row.n3, row.n4, row.n5, row.n6, row.n7, row.n8] == list(s.newtons)
        assert (row.cmd_vx, row.cmd_vy, row.cmd_vz, row.cmd_wz) == s.command
        assert (row.tool_x, row.tool_y, row.tool_z, row.tool_yaw) == s.pose
        assert (row.j1, row.j2, row.j3, row.j4, row.j5, row.j6) == s.joints


def test_samples_are_committed_without_flush_or_stop(session_factory, subject_id, make_trial) -> None:
    trial_id = make_trial(subject_id)
    recorder = Recorder(session_factory).start()
    try:
        assert recorder.config.commit_interval_s <= 0.1  # the bound on sample latency
        recorder.record_samples(_sample(trial_id, seq) for seq in range(100))
        deadline = time.monotonic() + 5.0
        while _count(session_factory) < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _count(session_factory) == 100  # seen from another connection: committed, not just buffered
    finally:
        recorder.stop()


def test_an_event_is_committed_when_its_future_resolves(session_factory, subject_id, make_trial) -> None:
    trial_id = make_trial(subject_id)
    with Recorder(session_factory) as recorder:
        recorder.record_samples(_sample(trial_id, seq) for seq in range(10))
        event_id = recorder.record_event(type="stale_input", trial_id=trial_id, payload={"age_ms": 120}).result(5)
        with session_factory() as session:
            event = session.get(Event, event_id)
            assert (event.type, event.source, event.payload) == ("stale_input", "station", {"age_ms": 120})
            # The samples recorded before the event were written with it (same order as they arrived).
            assert session.scalar(select(func.count()).select_from(SampleRow)) == 10


def test_a_retried_event_with_the_same_key_is_recorded_once(session_factory, subject_id) -> None:
    with Recorder(session_factory) as recorder:
        first = recorder.record_event(type="estop", idempotency_key="estop-1").result(5)
        second = recorder.record_event(type="estop", idempotency_key="estop-1").result(5)
    assert first == second
    assert _count(session_factory, Event) == 1


def test_a_full_buffer_drops_and_counts_instead_of_blocking(session_factory) -> None:
    recorder = Recorder(session_factory, config=RecorderConfig(max_buffered_samples=50))
    # Not started: nothing drains, so the buffer fills; the caller is never made to wait.
    accepted = recorder.record_samples(_sample(None, seq) for seq in range(80))
    stats = recorder.stats()
    assert (accepted, stats.dropped, stats.received, stats.buffered) == (50, 30, 80, 50)
    recorder.start()
    recorder.stop()
    assert _count(session_factory) == 50


def test_stop_drains_everything_buffered(session_factory, subject_id, make_trial) -> None:
    trial_id = make_trial(subject_id)
    recorder = Recorder(session_factory, config=RecorderConfig(commit_interval_s=0.1)).start()
    recorder.record_samples(_sample(trial_id, seq) for seq in range(12_000))
    recorder.stop()
    assert _count(session_factory) == 12_000
    assert not recorder.running


def test_a_bad_row_is_rejected_without_losing_its_batch(session_factory, subject_id, make_trial) -> None:
    trial_id = make_trial(subject_id)
    with Recorder(session_factory) as recorder:
        recorder.record_samples([_sample(trial_id, 0), _sample(999_999, 1), _sample(trial_id, 2)])
        recorder.record_sample({"t_ns": 5, "seq": 3, "trial_id": trial_id})  # a dict keyed by column works
        recorder.record_sample(SampleRecord(t_ns=6, seq=4, counts=(1, 2, 3)))  # 3 counts, not 8: rejected
        assert recorder.flush(10.0)
    with session_factory() as session:
        assert session.scalars(select(SampleRow.seq).order_by(SampleRow.seq)).all() == [0, 2, 3]
    assert recorder.stats().rejected == 2


def test_submit_before_start_is_refused(session_factory) -> None:
    with pytest.raises(RuntimeError, match="not running"):
        Recorder(session_factory).submit(lambda session: None)
