"""Fixtures of the database tests (the database fixtures themselves are in tests/conftest.py)."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session, sessionmaker


@pytest.fixture
def subject_id(session_factory: sessionmaker[Session]) -> int:
    """A study with one subject (and its schedule); returns the subject id."""
    from app.db.models import Schedule, Study, Subject

    with session_factory() as session:
        study = Study(name="study", definition_name="tiny", definition={"name": "tiny"}, seed=7)
        session.add(study)
        session.flush()
        subject = Subject(study_id=study.id, code="S01", sex="female", age=30)
        session.add(subject)
        session.flush()
        session.add(Schedule(subject_id=subject.id, counterbalance_group=1, first_interface="pedal",
                             interface_order="pedal,buttons", seed=7, subject_index=0, tie_broken=True))
        session.commit()
        return subject.id


@pytest.fixture
def make_trial(session_factory: sessionmaker[Session]):
    """make_trial(subject_id, index=1, status="running") -> trial id."""
    import time

    from app.db.models import Trial

    def make(subject: int, *, index: int = 1, status: str = "running") -> int:
        with session_factory() as session:
            trial = Trial(subject_id=subject, task="peg", interface="pedal", phase="task", index=index,
                          arrangement_index=0, day=2, status=status, started_ns=time.monotonic_ns())
            session.add(trial)
            session.commit()
            return trial.id

    return make
