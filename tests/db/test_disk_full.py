"""The recorder on a disk that fills (issue 23, finding 2): a real tmpfs of a few MB, filled to ENOSPC.

Done when "every sample either stored, spooled, or counted as lost in the trial's record; none is lost
silently": the recorder notices the first write the disk refuses (SQLITE_FULL), says why, tells the
station (which stops the run), keeps the blocks in the spool (on another disk) or in memory up to its
bound, counts the rest per trial, and once there is room writes everything it kept and a
``samples_lost`` event with the count.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import select

from app.db import records
from app.db.blocks import read_samples
from app.db.migrate import upgrade_to_head
from app.db.models import Event, Study
from app.db.recorder import Recorder, RecorderConfig, SampleRecord
from app.db.session import make_engine, make_sessionmaker
from app.db.spool import Spool
from tests.small_disk import fill, small_disk

pytestmark = pytest.mark.integration  # mounts a tmpfs, fills it

KEPT = 300  # the memory's bound in samples, small enough that a test goes past it


def _trial(url: str):
    upgrade_to_head(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    with factory() as s:
        study = Study(name="full disk", definition_name="a3", definition={}, seed=3)
        s.add(study)
        s.commit()
        subject = records.enrol_subject(s, study_id=study.id, code="F1", sex="female", age=None,
                                        interfaces=("pedal", "buttons"), who="t")
        trial_id = records.start_trial(s, subject_id=subject.id, task="peg", interface="pedal", phase="task").id
    return engine, factory, trial_id


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)  # polling interval of the condition above
    return pred()


class Feed:
    """Samples of one trial at 1 kHz device time, seq 0, 1, 2..., handed over 100 at a time."""

    def __init__(self, recorder: Recorder, trial_id: int) -> None:
        self.recorder, self.trial_id, self.seq = recorder, trial_id, 0

    def push(self, n: int) -> None:
        for _ in range(n):
            self.recorder.record_sample(SampleRecord(t_ns=1_000_000 * (self.seq + 1), seq=self.seq,
                                                     counts=[self.seq % 1024] * 8, trial_id=self.trial_id))
            self.seq += 1

    def until(self, pred, limit: int) -> None:
        """Push a block at a time until ``pred()``, at most ``limit`` samples (a disk that never fills)."""
        while not pred():
            assert self.seq < limit, f"{limit} samples written without the condition: {self.recorder.stats()}"
            self.push(100)
            time.sleep(0.01)  # the writer's turn: a block is due at 100 samples


def _settled(recorder: Recorder, fed: int) -> bool:
    """Every sample fed is accounted for: written (or kept, or spooled) or counted lost. (The buffer can be
    empty while the writer holds a batch it took from it: "buffered == 0" is not this.)"""
    st = recorder.stats()
    return st.written + st.samples_lost + st.rejected + st.dropped == fed


def _lost_counts(factory, trial_id: int) -> list[dict]:
    with factory() as s:
        return [e.payload for e in s.scalars(select(Event).where(Event.type == "samples_lost",
                                                                 Event.trial_id == trial_id))]


def test_a_full_disk_keeps_samples_in_memory_counts_those_beyond_and_writes_all_once_there_is_room(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", 8) as disk:
        engine, factory, trial_id = _trial(f"sqlite:///{disk / 'station.db'}")
        lost = threading.Event()
        recorder = Recorder(factory, spool=Spool(disk / "spool"), config=RecorderConfig(max_kept_samples=KEPT),
                            on_lost=lost.set, retry_s=0.1).start()
        feed = Feed(recorder, trial_id)
        try:
            feed.push(500)
            assert recorder.flush(10)
            before = recorder.stats()
            assert (before.written, before.database_lost) == (500, False)
            filler = fill(disk)
            # SQLite may still place a block or two in pages it had: the first it cannot is the signal
            feed.until(lambda: recorder.stats().database_lost, 200_000)
            assert lost.wait(5), "the station was not told"
            feed.push(2 * KEPT)  # more than memory keeps
            assert _wait(lambda: _settled(recorder, feed.seq), 10), recorder.stats()
            full = recorder.stats()
            assert full.loss == "disk full" and full.database_lost
            assert full.spooled == 0  # the spool is on the full disk too: memory took the blocks
            assert 0 < full.kept <= KEPT and full.samples_lost > 0
            assert full.received == feed.seq and full.dropped == full.rejected == 0
            assert not list((disk / "spool").glob(".*.tmp")), "a half-written spool file was left behind"
            filler.unlink()  # the experimenter frees space
            assert _wait(lambda: not recorder.stats().database_lost, 30), recorder.stats()
            after = recorder.stats()
            assert (after.kept, after.spooled, after.held, after.samples_lost) == (0, 0, 0, full.samples_lost)
        finally:
            recorder.stop()
        # every sample is in the database once or counted lost in the trial's record, none twice
        with factory() as s:
            seq = read_samples(s, trial_id=trial_id)["seq"].tolist()
        assert len(seq) == len(set(seq))
        counts = _lost_counts(factory, trial_id)
        assert [c["reason"] for c in counts] == ["disk full"]
        assert len(seq) + sum(c["samples"] for c in counts) == feed.seq
        assert seq[:500] == list(range(500))
        engine.dispose()


def test_with_the_spool_on_another_disk_a_full_database_disk_loses_nothing(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", 8) as disk:
        engine, factory, trial_id = _trial(f"sqlite:///{disk / 'station.db'}")
        spool = Spool(tmp_path / "spool")  # STATION_SPOOL_DIR on the system disk
        recorder = Recorder(factory, spool=spool, config=RecorderConfig(max_kept_samples=KEPT), retry_s=0.1).start()
        feed = Feed(recorder, trial_id)
        try:
            filler = fill(disk)
            feed.until(lambda: recorder.stats().database_lost, 200_000)
            feed.push(2 * KEPT)
            assert _wait(lambda: _settled(recorder, feed.seq), 10), recorder.stats()
            full = recorder.stats()
            assert full.spooled > 0 and (full.kept, full.samples_lost) == (0, 0)
            filler.unlink()
            assert _wait(lambda: not recorder.stats().database_lost, 30), recorder.stats()
            assert len(spool) == 0
        finally:
            recorder.stop()
        with factory() as s:
            seq = read_samples(s, trial_id=trial_id)["seq"].tolist()
        assert sorted(seq) == list(range(feed.seq)) and _lost_counts(factory, trial_id) == []
        engine.dispose()
