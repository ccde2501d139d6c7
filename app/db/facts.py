"""Database rows -> the phase engine's :class:`app.study.SubjectFacts`.

Why its own module: the engine is a pure function of recorded facts, so resuming after a restart is
"rebuild the facts, ask again". This is the one place that knows how each fact is recorded:

- captures: completed ``calibration_captures`` rows; interface-2 button rounds are captures with
  ``direction = "round"`` (``repetition`` = round number), counted into ``button_rounds_done``;
- skipping the optional diagonals: an event of type ``diagonals_skipped``;
- practice: a finished trial with ``phase = "practice"`` on its protocol day;
- mapping: the subject's active ``mapping_models`` row;
- breaks, sessions, questionnaires, the dominant leg: their own tables.
"""

from __future__ import annotations

import logging

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import (
    Break,
    CalibrationCapture,
    DominantLegResult,
    Event,
    MappingModel,
    QuestionnaireAnswer,
    Schedule,
    StudySession,
    Subject,
    Trial,
)
from app.study import (
    Assignment,
    BreakFact,
    CaptureFact,
    DominantLegFacts,
    MappingFact,
    PracticeFact,
    SessionFact,
    SubjectFacts,
    TrialFact,
)

logger = logging.getLogger(__name__)

BUTTON_ROUND = "round"
DIAGONALS_SKIPPED = "diagonals_skipped"


def assignment_of(schedule: Schedule) -> Assignment:
    first, second = schedule.interface_order.split(",")
    return Assignment(
        group=schedule.counterbalance_group, interface_order=(first, second), seed=schedule.seed,
        subject_index=schedule.subject_index, tie_broken=schedule.tie_broken,
    )


def kicks_of(row: DominantLegResult) -> tuple[str, ...]:
    return tuple(k for k in (row.kick1, row.kick2, row.kick3) if k is not None)


def subject_facts(session: Session, subject: Subject) -> SubjectFacts:
    """Everything recorded about ``subject`` that decides its next protocol step."""
    sid = subject.id
    schedule = session.scalars(select(Schedule).where(Schedule.subject_id == sid)).one()
    leg_row = session.scalars(select(DominantLegResult).where(DominantLegResult.subject_id == sid)).first()
    leg = None
    if leg_row is not None:
        leg = DominantLegFacts(
            kicks=kicks_of(leg_row), self_report=leg_row.self_report, backup_test=leg_row.backup_test,
            backup=leg_row.backup_result,
        )
    captures = session.scalars(
        select(CalibrationCapture)
        .where(CalibrationCapture.subject_id == sid, CalibrationCapture.status == "completed")
        .order_by(CalibrationCapture.id)
    ).all()
    rounds = {c.repetition for c in captures if c.direction == BUTTON_ROUND}
    # Rounds count in order: round 3 done without round 2 still leaves round 2 to do.
    rounds_done = 0
    while rounds_done + 1 in rounds:
        rounds_done += 1
    skipped = session.scalars(
        select(Event.id).where(Event.subject_id == sid, Event.type == DIAGONALS_SKIPPED).limit(1)
    ).first()
    model = session.scalars(
        select(MappingModel).where(MappingModel.subject_id == sid, MappingModel.active.is_(True))
        .order_by(MappingModel.id.desc())
    ).first()
    trials = session.scalars(select(Trial).where(Trial.subject_id == sid).order_by(Trial.id)).all()
    practices = tuple(
        PracticeFact(t.task, t.interface, t.day)
        for t in trials
        if t.phase == "practice" and t.status != "running" and t.day is not None
    )
    breaks = session.scalars(select(Break).where(Break.subject_id == sid).order_by(Break.id)).all()
    answered = session.scalars(
        select(QuestionnaireAnswer.interface).where(QuestionnaireAnswer.subject_id == sid)
    ).all()
    sittings = session.scalars(
        select(StudySession).where(StudySession.subject_id == sid).order_by(StudySession.id)
    ).all()
    return SubjectFacts(
        subject_code=subject.code,
        assignment=assignment_of(schedule),
        dominant_leg=leg,
        captures=tuple(
            CaptureFact(c.interface, c.direction, c.repetition) for c in captures if c.direction != BUTTON_ROUND
        ),
        diagonals_skipped=skipped is not None,
        mapping=None if model is None else MappingFact(model.method, True),
        button_rounds_done=rounds_done,
        practices=practices,
        trials=tuple(
            TrialFact(t.task, t.interface, t.phase, t.index, t.status, None, t.ended_at)
            for t in trials
            if t.phase != "practice" or t.status == "running"
        ),
        breaks=tuple(
            BreakFact(b.task, b.interface, b.phase, b.after_successes, b.started_at, b.ended_at) for b in breaks
        ),
        questionnaires_done=tuple(answered),
        sessions=tuple(SessionFact(s.day, s.started_at, s.ended_at) for s in sittings),
    )
