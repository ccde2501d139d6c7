"""Subjects: enrolment (with the counterbalanced schedule), correction, and the protocol's next action.

Why here: the console asks one subject's next step from the records alone (app.study.progress over
app.db.facts), so it sits with the subject it is about; every write is an app.db.records function.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import NextActionOut, ScheduleOut, SubjectDetail, SubjectIn, SubjectPatch
from app.auth.deps import Authorized
from app.db import records
from app.db.facts import subject_facts
from app.db.models import Schedule, Study, Subject, utcnow
from app.db.records import get_or_404
from app.study import progress

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


def _subject_detail(db: SessionDep, subject: Subject) -> SubjectDetail:
    schedule = db.scalars(select(Schedule).where(Schedule.subject_id == subject.id)).first()
    out = SubjectDetail.model_validate(subject)
    out.schedule = None if schedule is None else ScheduleOut.model_validate(schedule)
    return out


@router.post("/studies/{study_id}/subjects", status_code=201, response_model=SubjectDetail, tags=["subjects"],
             summary="Register a subject and draw their counterbalanced interface order")
def create_subject(study_id: int, body: SubjectIn, db: SessionDep, definition: DefinitionDep,
                   who: WhoDep) -> SubjectDetail:
    interfaces = [definition.interface_by_number(1).key, definition.interface_by_number(2).key]
    subject = records.enrol_subject(db, study_id=study_id, code=body.code, sex=body.sex, age=body.age,
                                    interfaces=interfaces, who=who)
    return _subject_detail(db, subject)


@router.get("/studies/{study_id}/subjects", response_model=list[SubjectDetail], tags=["subjects"],
            summary="The study's subjects with their schedules")
def list_subjects(study_id: int, db: SessionDep) -> list[SubjectDetail]:
    get_or_404(db, Study, study_id)
    subjects = db.scalars(select(Subject).where(Subject.study_id == study_id).order_by(Subject.id)).all()
    return [_subject_detail(db, s) for s in subjects]


@router.get("/subjects/{subject_id}", response_model=SubjectDetail, tags=["subjects"], summary="One subject")
def get_subject(subject_id: int, db: SessionDep) -> SubjectDetail:
    return _subject_detail(db, get_or_404(db, Subject, subject_id))


@router.patch("/subjects/{subject_id}", response_model=SubjectDetail, tags=["subjects"],
              summary="Correct a subject's code, sex or age (audited, with a reason)")
def patch_subject(subject_id: int, body: SubjectPatch, db: SessionDep, who: WhoDep) -> SubjectDetail:
    subject = get_or_404(db, Subject, subject_id)
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    records.correct_subject(db, subject, changes, who=who, reason=body.reason)
    return _subject_detail(db, subject)


@router.get("/subjects/{subject_id}/schedule", response_model=ScheduleOut, tags=["subjects"],
            summary="The subject's counterbalance group, interface order and seed")
def get_schedule(subject_id: int, db: SessionDep) -> Schedule:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(Schedule).where(Schedule.subject_id == subject_id)).one()


@router.get("/subjects/{subject_id}/next-action", response_model=NextActionOut, tags=["protocol"],
            summary="What the experimenter does next for this subject (from the records alone)")
def get_next_action(subject_id: int, db: SessionDep, definition: DefinitionDep) -> NextActionOut:
    facts = subject_facts(db, get_or_404(db, Subject, subject_id))
    prog = progress(definition, facts, now=utcnow())  # now: the rest between a day's parts (A3)
    return NextActionOut(subject_id=subject_id, action=prog.current.to_dict(), progress=prog.to_dict())
