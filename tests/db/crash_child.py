"""Child process for test_crash.py: records a trial, events and samples, says READY, keeps recording.

Run as ``python crash_child.py <database url> [<progress file>]``; the test kills it with SIGKILL
mid-recording. With a progress file, the child keeps recording at the 1 kHz tick and writes the seq
of the last sample it handed to the recorder into that file through a shared memory map (no system
call per sample, and what it wrote is still there after the kill), so the test knows what was lost.
"""

from __future__ import annotations

import json
import mmap
import struct
import sys
import time
from pathlib import Path

from app.db import records
from app.db.models import Schedule, Study, Subject
from app.db.recorder import Recorder, SampleRecord
from app.db.session import make_engine, make_sessionmaker


def main() -> None:
    factory = make_sessionmaker(make_engine(sys.argv[1]))
    with factory() as session:
        study = Study(name="crash", definition_name="tiny", definition={}, seed=1)
        session.add(study)
        session.flush()
        subject = Subject(study_id=study.id, code="K01", sex="male", age=41)
        session.add(subject)
        session.flush()
        session.add(Schedule(subject_id=subject.id, counterbalance_group=2, first_interface="buttons",
                             interface_order="buttons,pedal", seed=1, subject_index=0, tie_broken=True))
        session.commit()
        trial = records.start_trial(session, subject_id=subject.id, task="wire", interface="pedal", phase="task",
                                    day=3)
        records.record_person_event(session, type="eye_check_start", source="observer", subject_id=None,
                                    trial_id=None, text=None, payload=None, idempotency_key="look-1")
        records.record_person_event(session, type="wrong_movement", source="experimenter", subject_id=subject.id,
                                    trial_id=None, text=None, payload=None, idempotency_key=None)
        trial_id, subject_id = trial.id, subject.id
    recorder = Recorder(factory).start()
    seq = 0
    for _ in range(3000):
        recorder.record_sample(SampleRecord(t_ns=time.monotonic_ns(), seq=seq, trial_id=trial_id,
                                            newtons=(-0.5,) * 8))
        seq += 1
    event_id = recorder.record_event(type="collision_start", trial_id=trial_id, subject_id=subject_id).result(10)
    assert recorder.flush(10)
    committed = seq
    print(json.dumps({"trial_id": trial_id, "event_id": event_id, "samples": committed}), flush=True)
    if len(sys.argv) > 2:
        _record_at_the_tick(recorder, trial_id, seq, Path(sys.argv[2]))
    while True:  # keep the writer busy until the parent kills us
        recorder.record_sample(SampleRecord(t_ns=time.monotonic_ns(), seq=seq, trial_id=trial_id))
        seq += 1
        time.sleep(0.0005)


def _record_at_the_tick(recorder: Recorder, trial_id: int, seq: int, progress: Path) -> None:
    with progress.open("r+b") as file:
        shared = mmap.mmap(file.fileno(), 8)
    tick_ns = 1_000_000
    next_ns = time.monotonic_ns()
    while True:
        recorder.record_sample(SampleRecord(t_ns=time.monotonic_ns(), seq=seq, trial_id=trial_id,
                                            newtons=(-0.5,) * 8))
        shared[:8] = struct.pack("<q", seq)  # after the hand-over: this sample is the recorder's now
        seq += 1
        next_ns += tick_ns
        time.sleep(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))


if __name__ == "__main__":
    main()
