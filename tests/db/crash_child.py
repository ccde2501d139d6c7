"""Child process for test_crash.py: records a trial, events and samples, says READY, keeps recording.

Run as ``python crash_child.py <database url>``; the test kills it with SIGKILL mid-recording.
"""

from __future__ import annotations

import json
import sys
import time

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
    while True:  # keep the writer busy until the parent kills us
        recorder.record_sample(SampleRecord(t_ns=time.monotonic_ns(), seq=seq, trial_id=trial_id))
        seq += 1
        time.sleep(0.0005)


if __name__ == "__main__":
    main()
