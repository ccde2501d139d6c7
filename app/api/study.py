"""The study's REST API: studies, subjects, schedule, sessions, dominant leg, captures, mapping models,
trials, breaks, events from people, questionnaires, the protocol's next action, the audit log, export.

Why one router: the experimenter's console, the observer's tablet, the subject's screen and the admin's
export page all speak to the same records; each route parses its input (pydantic), calls one function of
``app.db.records`` / ``app.study`` and shapes the answer. Every bad input is a 4xx with a message: 404 for
an unknown id, 409 for a conflict (a second running trial, a duplicate code), 422 for invalid values.
Times: the server stamps every event and trial on its own clocks (UTC and monotonic ns).
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Sequence
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from app.api.deps import (
    DefinitionDep,
    EngineDep,
    RecordErrorRoute,
    SessionDep,
    StrictIn,
    WhoDep,
    capture_recorder,
)
from app.api.runs import stop_run_of_trial
from app.auth.deps import Authorized
from app.db import export, records
from app.db.blocks import count_samples
from app.db.facts import BUTTON_ROUND, DIAGONALS_SKIPPED, kicks_of, subject_facts
from app.db.models import (
    Break,
    CalibrationCapture,
    DominantLegResult,
    Evaluation,
    Event,
    EventSource,
    Interface,
    Leg,
    MappingAccuracy,
    MappingModel,
    QuestionnaireAnswer,
    Schedule,
    Sex,
    Study,
    StudySession,
    Subject,
    Task,
    Trial,
    TrialPhase,
    audit,
    utcnow,
)
from app.db.records import ConflictError, InvalidError, get_or_404
from app.study import (
    assign_group,
    dominant_leg,
    next_action,
    progress,
    validate_answers,
)
from app.study.definition import CalibrationPhase, DominantLegPhase, HabituationPhase, StudyDefinition

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])

PersonEventType = Literal["eye_check_start", "eye_check_stop", "wrong_movement", "note"]
BackupTestName = Literal["step_forward", "one_leg_balance"]


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# Bounds of the free-text and integer fields: what the columns hold (String(n), 32-bit INTEGER).
Int32 = Annotated[int, Field(ge=-(2**31), le=2**31 - 1)]
Count = Annotated[int, Field(ge=0, le=2**31 - 1)]


def _check_day(definition: StudyDefinition, day: int | None) -> None:
    """A protocol day must be one of the loaded study definition's days."""
    if day is None:
        return
    days = [d.day for d in definition.days]
    if day not in days:
        raise InvalidError(f"day {day} is not a day of study {definition.name!r}; its days are "
                           f"{', '.join(map(str, days))}")


def capture_plan(definition: StudyDefinition, interface: str) -> dict[str, int]:
    """The captures the definition asks of an interface: direction (or 'round') -> repetitions."""
    plan: dict[str, int] = {}
    for _day, ph in definition.phases():
        if isinstance(ph, CalibrationPhase) and ph.interface == interface:
            plan["rest"] = max(plan.get("rest", 0), ph.rest.repetitions)
            for group in (ph.single, ph.diagonal):
                if group is not None:
                    for d in group.directions:
                        plan[d] = max(plan.get(d, 0), group.repetitions)
        elif isinstance(ph, HabituationPhase) and ph.interface == interface:
            plan[BUTTON_ROUND] = max(plan.get(BUTTON_ROUND, 0), ph.rounds)
    return plan


# -- studies ------------------------------------------------------------------------------------------
class StudyIn(StrictIn):
    name: str = Field(min_length=1, max_length=100, description="Unique name of this study run")
    seed: Int32 | None = Field(None, description="Counterbalancing seed; default: the definition's seed")


class StudyOut(_Out):
    id: int
    name: str
    definition_name: str
    seed: int
    created_at: dt.datetime


@router.post("/studies", status_code=201, response_model=StudyOut, tags=["studies"],
             summary="Create a study run from the loaded study definition")
def create_study(body: StudyIn, db: SessionDep, definition: DefinitionDep, who: WhoDep) -> Study:
    if db.scalars(select(Study).where(Study.name == body.name)).first() is not None:
        raise ConflictError(f"a study named {body.name!r} already exists")
    study = Study(
        name=body.name, definition_name=definition.name, definition=definition.model_dump(mode="json"),
        seed=definition.counterbalance.seed if body.seed is None else body.seed,
    )
    db.add(study)
    db.flush()
    audit(db, who=who, action="create", table_name="studies", row_id=study.id, new_value=study.name)
    db.commit()
    return study


@router.get("/studies", response_model=list[StudyOut], tags=["studies"], summary="List studies")
def list_studies(db: SessionDep) -> Sequence[Study]:
    return db.scalars(select(Study).order_by(Study.id)).all()


@router.get("/studies/{study_id}", response_model=StudyOut, tags=["studies"], summary="One study")
def get_study(study_id: int, db: SessionDep) -> Study:
    return get_or_404(db, Study, study_id)


# -- subjects and schedule ------------------------------------------------------------------------------
class SubjectIn(StrictIn):
    code: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$",
                      description="Pseudonymous code (letters, digits, _ . -); never a name")
    sex: Sex
    age: int | None = Field(None, ge=0, lt=150, description="Age in years")


class SubjectPatch(StrictIn):
    code: str | None = Field(None, min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$")
    sex: Sex | None = None
    age: int | None = Field(None, ge=0, lt=150)
    reason: str = Field(min_length=1, description="Why the record is corrected (kept in the audit log)")


class ScheduleOut(_Out):
    id: int
    subject_id: int
    counterbalance_group: int
    first_interface: str
    interface_order: str
    seed: int
    subject_index: int
    tie_broken: bool
    created_at: dt.datetime


class SubjectOut(_Out):
    id: int
    study_id: int
    code: str
    sex: str
    age: int | None
    dominant_leg: str | None
    created_at: dt.datetime


class SubjectDetail(SubjectOut):
    schedule: ScheduleOut | None = None


def _subject_detail(db: SessionDep, subject: Subject) -> SubjectDetail:
    schedule = db.scalars(select(Schedule).where(Schedule.subject_id == subject.id)).first()
    out = SubjectDetail.model_validate(subject)
    out.schedule = None if schedule is None else ScheduleOut.model_validate(schedule)
    return out


@router.post("/studies/{study_id}/subjects", status_code=201, response_model=SubjectDetail, tags=["subjects"],
             summary="Register a subject and draw their counterbalanced interface order")
def create_subject(study_id: int, body: SubjectIn, db: SessionDep, definition: DefinitionDep,
                   who: WhoDep) -> SubjectDetail:
    study = get_or_404(db, Study, study_id)
    if db.scalars(select(Subject).where(Subject.study_id == study_id, Subject.code == body.code)).first():
        raise ConflictError(f"subject code {body.code!r} already exists in study {study_id}")
    groups = db.scalars(
        select(Schedule.counterbalance_group).join(Subject, Subject.id == Schedule.subject_id)
        .where(Subject.study_id == study_id).order_by(Schedule.subject_index)
    ).all()
    interfaces = [definition.interface_by_number(1).key, definition.interface_by_number(2).key]
    assignment = assign_group(groups, seed=study.seed, subject_index=len(groups), interfaces=interfaces)
    subject = Subject(study_id=study_id, code=body.code, sex=body.sex, age=body.age)
    db.add(subject)
    db.flush()
    db.add(Schedule(
        subject_id=subject.id, counterbalance_group=assignment.group,
        first_interface=assignment.interface_order[0], interface_order=",".join(assignment.interface_order),
        seed=assignment.seed, subject_index=assignment.subject_index, tie_broken=assignment.tie_broken,
    ))
    audit(db, who=who, action="create", table_name="subjects", row_id=subject.id, new_value=subject.code)
    db.commit()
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
    if "code" in changes and db.scalars(select(Subject).where(
            Subject.study_id == subject.study_id, Subject.code == changes["code"], Subject.id != subject_id)).first():
        raise ConflictError(f"subject code {changes['code']!r} already exists")
    records.correct_fields(db, subject, changes, who=who, reason=body.reason, allowed=("code", "sex", "age"))
    return _subject_detail(db, subject)


@router.get("/subjects/{subject_id}/schedule", response_model=ScheduleOut, tags=["subjects"],
            summary="The subject's counterbalance group, interface order and seed")
def get_schedule(subject_id: int, db: SessionDep) -> Schedule:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(Schedule).where(Schedule.subject_id == subject_id)).one()


# -- the protocol engine ----------------------------------------------------------------------------------
class NextActionOut(BaseModel):
    subject_id: int
    action: dict[str, Any] = Field(description="app.study Action: kind, instruction and its parameters")
    progress: dict[str, Any] = Field(description="Per-part counters of the protocol")


@router.get("/subjects/{subject_id}/next-action", response_model=NextActionOut, tags=["protocol"],
            summary="What the experimenter does next for this subject (from the records alone)")
def get_next_action(subject_id: int, db: SessionDep, definition: DefinitionDep) -> NextActionOut:
    facts = subject_facts(db, get_or_404(db, Subject, subject_id))
    prog = progress(definition, facts, now=utcnow())  # now: the rest between a day's parts (A3)
    return NextActionOut(subject_id=subject_id, action=prog.current.to_dict(), progress=prog.to_dict())


# -- sessions ---------------------------------------------------------------------------------------------
class SessionIn(StrictIn):
    day: int = Field(ge=1, le=366, description="Protocol day: one of the study definition's days (1-4 in A3)")
    phase: str = Field("", max_length=40, description="Protocol phase of the sitting (free label)")


class SessionOut(_Out):
    id: int
    subject_id: int
    day: int
    phase: str
    started_at: dt.datetime
    ended_at: dt.datetime | None


@router.post("/subjects/{subject_id}/sessions", status_code=201, response_model=SessionOut, tags=["sessions"],
             summary="Open a day's session (one open session per subject)")
def start_session(subject_id: int, body: SessionIn, db: SessionDep, who: WhoDep,
                  definition: DefinitionDep) -> StudySession:
    get_or_404(db, Subject, subject_id)
    _check_day(definition, body.day)
    open_session = db.scalars(select(StudySession).where(
        StudySession.subject_id == subject_id, StudySession.ended_at.is_(None))).first()
    if open_session is not None:
        raise ConflictError(f"session {open_session.id} (day {open_session.day}) is still open; end it first")
    row = StudySession(subject_id=subject_id, day=body.day, phase=body.phase or f"day {body.day}")
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="sessions", row_id=row.id, new_value=f"day {body.day}")
    db.commit()
    return row


@router.post("/sessions/{session_id}/end", response_model=SessionOut, tags=["sessions"], summary="Close a session")
def end_session(session_id: int, db: SessionDep, who: WhoDep) -> StudySession:
    row = get_or_404(db, StudySession, session_id)
    if row.ended_at is not None:
        raise ConflictError(f"session {session_id} already ended at {row.ended_at.isoformat()}")
    if records.running_trial(db, subject_id=row.subject_id) is not None:
        raise ConflictError("a trial is still running; finish or interrupt it before ending the session")
    row.ended_at = utcnow()
    audit(db, who=who, action="update", table_name="sessions", row_id=row.id, field="ended_at",
          new_value=row.ended_at.isoformat())
    db.commit()
    return row


@router.get("/subjects/{subject_id}/sessions", response_model=list[SessionOut], tags=["sessions"],
            summary="The subject's sessions")
def list_sessions(subject_id: int, db: SessionDep) -> Sequence[StudySession]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(StudySession).where(StudySession.subject_id == subject_id)
                      .order_by(StudySession.id)).all()


def _open_session(db: SessionDep, subject_id: int) -> StudySession | None:
    return db.scalars(select(StudySession).where(
        StudySession.subject_id == subject_id, StudySession.ended_at.is_(None))).first()


# -- dominant leg -------------------------------------------------------------------------------------------
class KickIn(StrictIn):
    leg: Leg = Field(description="The leg that kicked the ball")


class DominantLegIn(StrictIn):
    self_report: Leg | None = Field(None, description="The leg the subject says they prefer")
    backup_test: BackupTestName | None = None
    backup_result: Leg | None = Field(None, description="The leg the backup test showed")
    reason: str | None = Field(None, description="Needed when changing a value already recorded")


class DominantLegOut(_Out):
    id: int
    subject_id: int
    kick1: str | None
    kick2: str | None
    kick3: str | None
    self_report: str | None
    backup_test: str | None
    backup_result: str | None
    result: str | None
    rule: str | None
    needs_backup: bool = False


def _leg_phase(definition: DefinitionDep) -> DominantLegPhase:
    for _day, ph in definition.phases():
        if isinstance(ph, DominantLegPhase):
            return ph
    raise InvalidError("the study definition has no dominant-leg phase")


def _decide_leg(db: SessionDep, row: DominantLegResult, definition: DefinitionDep, who: str) -> DominantLegOut:
    kicks = kicks_of(row)
    needs_backup = False
    if len(kicks) == _leg_phase(definition).kicks and row.self_report is not None:
        decision = dominant_leg(kicks, row.self_report, row.backup_result)  # type: ignore[arg-type]
        needs_backup = decision.needs_backup and decision.leg is None
        subject = get_or_404(db, Subject, row.subject_id)
        if decision.leg != row.result:
            audit(db, who=who, action="update", table_name="subjects", row_id=subject.id, field="dominant_leg",
                  old_value=subject.dominant_leg, new_value=decision.leg, reason=decision.rule)
        row.result, row.rule = decision.leg, decision.rule
        subject.dominant_leg = decision.leg
    row.updated_at = utcnow()
    db.commit()
    out = DominantLegOut.model_validate(row)
    out.needs_backup = needs_backup
    return out


def _leg_row(db: SessionDep, subject_id: int) -> DominantLegResult:
    get_or_404(db, Subject, subject_id)
    row = db.scalars(select(DominantLegResult).where(DominantLegResult.subject_id == subject_id)).first()
    if row is None:
        row = DominantLegResult(subject_id=subject_id)
        db.add(row)
        db.flush()
    return row


@router.post("/subjects/{subject_id}/dominant-leg/kicks", response_model=DominantLegOut, tags=["dominant leg"],
             summary="Record the leg of the next kick (A3.2: 3 kicks)")
def add_kick(subject_id: int, body: KickIn, db: SessionDep, definition: DefinitionDep,
             who: WhoDep) -> DominantLegOut:
    row = _leg_row(db, subject_id)
    kicks = kicks_of(row)
    wanted = _leg_phase(definition).kicks
    if len(kicks) >= min(wanted, 3):
        raise ConflictError(f"all {len(kicks)} kicks are already recorded")
    setattr(row, f"kick{len(kicks) + 1}", body.leg)
    audit(db, who=who, action="update", table_name="dominant_leg_results", row_id=row.id,
          field=f"kick{len(kicks) + 1}", new_value=body.leg)
    return _decide_leg(db, row, definition, who)


@router.put("/subjects/{subject_id}/dominant-leg", response_model=DominantLegOut, tags=["dominant leg"],
            summary="Record the self-report and the backup test; the result follows app.study's rule")
def put_dominant_leg(subject_id: int, body: DominantLegIn, db: SessionDep, definition: DefinitionDep,
                     who: WhoDep) -> DominantLegOut:
    row = _leg_row(db, subject_id)
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    for name, value in changes.items():
        old = getattr(row, name)
        if old == value:
            continue
        if old is not None and not body.reason:
            raise InvalidError(f"{name} is already {old!r}; changing it needs a 'reason'")
        setattr(row, name, value)
        audit(db, who=who, action="update", table_name="dominant_leg_results", row_id=row.id, field=name,
              old_value=old, new_value=value, reason=body.reason)
    return _decide_leg(db, row, definition, who)


@router.get("/subjects/{subject_id}/dominant-leg", response_model=DominantLegOut, tags=["dominant leg"],
            summary="The dominant-leg record")
def get_dominant_leg(subject_id: int, db: SessionDep) -> DominantLegResult:
    get_or_404(db, Subject, subject_id)
    row = db.scalars(select(DominantLegResult).where(DominantLegResult.subject_id == subject_id)).first()
    if row is None:
        raise records.NotFoundError(f"no dominant-leg record for subject {subject_id} yet")
    return row


# -- calibration captures -----------------------------------------------------------------------------------
class CaptureIn(StrictIn):
    interface: Interface
    direction: str = Field(min_length=1, max_length=40,
                           description=f"'rest', a direction code (F, B, L, R, TU, TD, S, P, diagonals), "
                                       f"or '{BUTTON_ROUND}' for an interface-2 button round")
    repetition: int = Field(ge=1, le=1000, description="1-based repetition (the round number for button "
                                                        "rounds), up to the definition's count")
    session_id: int | None = Field(None, ge=1, le=2**31 - 1)


class CaptureFinishIn(StrictIn):
    status: Literal["completed", "discarded"] = "completed"


class CaptureOut(_Out):
    id: int
    subject_id: int
    session_id: int | None
    interface: str
    direction: str
    repetition: int
    status: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    started_ns: int
    ended_ns: int | None
    n_samples: int = 0


@router.post("/subjects/{subject_id}/captures", status_code=201, response_model=CaptureOut,
             tags=["calibration"], summary="Start a calibration capture; the station tags samples with its id")
def start_capture(subject_id: int, body: CaptureIn, db: SessionDep, who: WhoDep,
                  definition: DefinitionDep, request: Request) -> CalibrationCapture:
    get_or_404(db, Subject, subject_id)
    plan = capture_plan(definition, body.interface)
    if body.direction not in plan:
        allowed = ", ".join(plan) or "none"
        raise InvalidError(f"direction {body.direction!r} is not a {body.interface} capture of study "
                           f"{definition.name!r}; allowed: {allowed}")
    if body.repetition > plan[body.direction]:
        raise InvalidError(f"repetition {body.repetition} of {body.direction!r}: study {definition.name!r} asks "
                           f"for {plan[body.direction]}")
    running = records.running_capture(db, subject_id=subject_id)
    if running is not None:
        raise ConflictError(f"capture {running.id} is still running; finish it first")
    if records.running_trial(db, subject_id=subject_id) is not None:
        raise ConflictError("a trial is running; captures happen outside trials")
    opened = _open_session(db, subject_id)
    row = CalibrationCapture(
        subject_id=subject_id, session_id=body.session_id or (opened.id if opened else None),
        interface=body.interface, direction=body.direction, repetition=body.repetition, status="running",
        started_ns=time.monotonic_ns(),
    )
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="calibration_captures", row_id=row.id,
          new_value=f"{body.interface} {body.direction} #{body.repetition}")
    db.commit()
    if (follower := capture_recorder(request, row.interface)) is not None:
        follower.begin(row.id, row.started_ns)  # after the commit: the capture exists before a sample is its
    return row


@router.post("/captures/{capture_id}/finish", response_model=CaptureOut, tags=["calibration"],
             summary="End a capture as completed (counts for the protocol) or discarded")
def finish_capture(capture_id: int, body: CaptureFinishIn, db: SessionDep, who: WhoDep,
                   request: Request) -> CaptureOut:
    row = get_or_404(db, CalibrationCapture, capture_id)
    if row.status != "running":
        raise ConflictError(f"capture {capture_id} is {row.status}, not running")
    row.status, row.ended_at, row.ended_ns = body.status, utcnow(), time.monotonic_ns()
    if (follower := capture_recorder(request, row.interface)) is not None:
        # told at the stamp, before the commit: a slow commit must not let later samples into the capture
        follower.end(row.id, row.ended_ns)
    audit(db, who=who, action="update", table_name="calibration_captures", row_id=row.id, field="status",
          old_value="running", new_value=body.status)
    db.commit()
    return _capture_out(db, row)


def _capture_out(db: SessionDep, row: CalibrationCapture) -> CaptureOut:
    out = CaptureOut.model_validate(row)
    out.n_samples = count_samples(db, capture_id=row.id)
    return out


@router.get("/subjects/{subject_id}/captures", response_model=list[CaptureOut], tags=["calibration"],
            summary="The subject's captures")
def list_captures(subject_id: int, db: SessionDep) -> list[CaptureOut]:
    get_or_404(db, Subject, subject_id)
    rows = db.scalars(select(CalibrationCapture).where(CalibrationCapture.subject_id == subject_id)
                      .order_by(CalibrationCapture.id)).all()
    return [_capture_out(db, r) for r in rows]


class SkipIn(StrictIn):
    reason: str | None = Field(None, max_length=500)


class EventOut(_Out):
    id: int
    subject_id: int | None
    trial_id: int | None
    capture_id: int | None
    type: str
    source: str
    t_ns: int
    at: dt.datetime
    task_clock_s: float | None = None
    payload: dict[str, Any] | None
    idempotency_key: str | None


@router.post("/subjects/{subject_id}/diagonals/skip", response_model=EventOut, tags=["calibration"],
             summary="Skip the optional diagonal captures (recorded as an event)")
def skip_diagonals(subject_id: int, body: SkipIn, db: SessionDep, who: WhoDep) -> Event:
    get_or_404(db, Subject, subject_id)
    event, created = records.create_event(
        db, type=DIAGONALS_SKIPPED, source="experimenter", subject_id=subject_id,
        payload={"reason": body.reason} if body.reason else None,
        idempotency_key=f"{DIAGONALS_SKIPPED}:{subject_id}",
    )
    if created:
        audit(db, who=who, action="create", table_name="events", row_id=event.id, new_value=DIAGONALS_SKIPPED,
              reason=body.reason)
    db.commit()
    return event


# -- mapping models ---------------------------------------------------------------------------------------
class AccuracyRow(StrictIn):
    model_config = ConfigDict(from_attributes=True, extra="forbid", allow_inf_nan=False)

    evaluation: Evaluation = Field("training", description=(
        "what the row was scored on: held_out or diagonal_test (the report's accuracy) or training (the "
        "model on its own fitting data, ~100 % by construction)"))
    direction: str = Field(min_length=1, max_length=40)
    n_samples: Count
    n_correct: Count
    accuracy: float | None = Field(None, ge=0, le=1, description="n_correct / n_samples; computed if omitted")
    mean_error_rad: float | None = None


class MappingModelIn(StrictIn):
    method: str = Field(min_length=1, max_length=40, description="Mapping method (Ch. 4), e.g. global_ica")
    model: dict[str, Any] = Field(description="The fitted model as the mapping code's JSON")
    accuracy: list[AccuracyRow] = Field(default_factory=list, description="One row per tested direction")
    active: bool = Field(True, description="Make this the subject's mapping in use")


class MappingModelOut(_Out):
    id: int
    subject_id: int
    method: str
    active: bool
    rate_hz: float | None = Field(None, description="rate the model was fitted and scored at; null = recorded")
    created_at: dt.datetime
    accuracy: list[AccuracyRow]


class MappingModelFull(MappingModelOut):
    model: dict[str, Any]


@router.post("/subjects/{subject_id}/mapping-models", status_code=201, response_model=MappingModelFull,
             tags=["calibration"], summary="Store a fitted mapping model and its accuracy table")
def create_mapping_model(subject_id: int, body: MappingModelIn, db: SessionDep, who: WhoDep) -> MappingModel:
    get_or_404(db, Subject, subject_id)
    seen: set[tuple[str, str]] = set()
    for r in body.accuracy:
        if r.n_correct > r.n_samples:
            raise InvalidError(f"accuracy row {r.direction!r}: n_correct {r.n_correct} > n_samples {r.n_samples}")
        if (r.evaluation, r.direction) in seen:
            raise InvalidError(f"accuracy row {r.direction!r} ({r.evaluation}) appears twice")
        seen.add((r.evaluation, r.direction))
    row = MappingModel(subject_id=subject_id, method=body.method, model=body.model, active=False)
    row.accuracy = [
        MappingAccuracy(
            evaluation=r.evaluation, direction=r.direction, n_samples=r.n_samples, n_correct=r.n_correct,
            accuracy=r.accuracy if r.accuracy is not None else (r.n_correct / r.n_samples if r.n_samples else 0.0),
            mean_error_rad=r.mean_error_rad,
        )
        for r in body.accuracy
    ]
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="mapping_models", row_id=row.id, new_value=body.method)
    if body.active:
        records.activate_model(db, row, who=who, reason="stored with active: true")
    db.commit()
    return row


@router.get("/subjects/{subject_id}/mapping-models", response_model=list[MappingModelOut], tags=["calibration"],
            summary="The subject's mapping models (metadata and accuracy tables)")
def list_mapping_models(subject_id: int, db: SessionDep) -> Sequence[MappingModel]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(MappingModel).where(MappingModel.subject_id == subject_id)
                      .order_by(MappingModel.id)).all()


@router.get("/mapping-models/{model_id}", response_model=MappingModelFull, tags=["calibration"],
            summary="One mapping model including its JSON")
def get_mapping_model(model_id: int, db: SessionDep) -> MappingModel:
    return get_or_404(db, MappingModel, model_id)


@router.post("/mapping-models/{model_id}/activate", response_model=MappingModelOut, tags=["calibration"],
             summary="Make this model the subject's mapping in use")
def activate_mapping_model(model_id: int, db: SessionDep, who: WhoDep) -> MappingModel:
    row = get_or_404(db, MappingModel, model_id)
    if records.activate_model(db, row, who=who):
        db.commit()
    return row


# -- trials -------------------------------------------------------------------------------------------------
class TrialIn(StrictIn):
    task: Task
    interface: Interface
    phase: TrialPhase
    index: int | None = Field(None, ge=1, le=10_000, description="Attempt number; default: the next free one")
    arrangement_index: int | None = Field(None, ge=0, le=10_000,
                                          description="Peg arrangement; default: the protocol's")
    day: int | None = Field(None, ge=1, le=366, description="Protocol day; default: the open session's day")
    session_id: int | None = Field(None, ge=1, le=2**31 - 1)


class TrialFinishIn(StrictIn):
    outcome: Literal["completed", "failed"] = Field(
        description="completed = successful trial; failed = ran to the end but did not succeed")
    completion_time_s: float | None = Field(None, ge=0, le=86_400, description="Task time, s (A3.4.1 / A3.4.2 "
                                            "rules); no longer than the trial ran on the station's clock")
    collisions_count: Count | None = Field(None, description="Ring-wire contacts (wire task)")
    collisions_duration_s: float | None = Field(None, ge=0, le=86_400, description="Total ring-wire contact, s")
    wrong_movements: Count | None = Field(
        None, description="The conductor's count of wrong movements (A3.4.1 (2)); default: their "
                          "wrong-movement events. The simulation's own count is sim_wrong_hits")


class TrialInterruptIn(StrictIn):
    reason: str = Field(min_length=1, max_length=2000)


class TrialPatch(StrictIn):
    completion_time_s: float | None = Field(None, ge=0, le=86_400)
    wrong_movements: Count | None = None
    collisions_count: Count | None = None
    collisions_duration_s: float | None = Field(None, ge=0, le=86_400)
    eye_checks_count: Count | None = None
    eye_checks_duration_s: float | None = Field(None, ge=0, le=86_400)
    status: Literal["completed", "failed"] | None = None
    reason: str = Field(min_length=1, description="Why the record is corrected (kept in the audit log)")


class TrialOut(_Out):
    id: int
    subject_id: int
    session_id: int | None
    task: str
    interface: str
    phase: str
    index: int
    day: int | None
    arrangement_index: int | None
    foot: str | None = Field(None, description="the foot on the interface (A3.1: the dominant leg)")
    wire_path: str | None = None
    start_plate: str | None = None
    finish_plate: str | None = None
    tool: str | None = None
    status: str
    completion_time_s: float | None
    wrong_movements: int
    sim_wrong_hits: int | None = None
    collisions_count: int
    collisions_duration_s: float
    eye_checks_count: int
    eye_checks_duration_s: float
    interrupted_reason: str | None
    started_at: dt.datetime
    ended_at: dt.datetime | None
    started_ns: int
    ended_ns: int | None


@router.post("/subjects/{subject_id}/trials", status_code=201, response_model=TrialOut, tags=["trials"],
             summary="Start a trial now (409 when the subject already has one running)")
def start_trial(subject_id: int, body: TrialIn, db: SessionDep, definition: DefinitionDep,
                who: WhoDep) -> Trial:
    subject = get_or_404(db, Subject, subject_id)
    _check_day(definition, body.day)
    if body.arrangement_index is not None and body.task == "peg":
        n = definition.tasks.peg.arrangements
        if body.arrangement_index >= n:
            raise InvalidError(f"arrangement_index {body.arrangement_index}: study {definition.name!r} has "
                               f"{n} peg arrangements (0..{n - 1})")
    opened = _open_session(db, subject_id)
    index, arrangement = body.index, body.arrangement_index
    if body.phase != "practice" and (index is None or arrangement is None):
        action = next_action(definition, subject_facts(db, subject))
        if (action.kind, action.task, action.interface, action.phase) == ("trial", body.task, body.interface,
                                                                          body.phase):
            index = action.trial_index if index is None else index
            arrangement = action.arrangement if arrangement is None else arrangement
    return records.start_trial(
        db, subject_id=subject_id, task=body.task, interface=body.interface, phase=body.phase, index=index,
        arrangement_index=arrangement, day=body.day or (opened.day if opened else None),
        session_id=body.session_id or (opened.id if opened else None), foot=subject.dominant_leg, who=who,
    )


@router.get("/subjects/{subject_id}/trials", response_model=list[TrialOut], tags=["trials"],
            summary="The subject's trials")
def list_trials(subject_id: int, db: SessionDep) -> Sequence[Trial]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(Trial).where(Trial.subject_id == subject_id).order_by(Trial.id)).all()


@router.get("/trials/{trial_id}", response_model=TrialOut, tags=["trials"],
            summary="One trial (eye checks and wrong movements are live while it runs)")
def get_trial(trial_id: int, db: SessionDep) -> Trial:
    return get_or_404(db, Trial, trial_id)


@router.post("/trials/{trial_id}/finish", response_model=TrialOut, tags=["trials"],
             summary="End a running trial as completed (successful) or failed, with its summary")
def finish_trial(trial_id: int, body: TrialFinishIn, db: SessionDep, who: WhoDep, request: Request) -> Trial:
    trial = get_or_404(db, Trial, trial_id)
    measures = None
    if trial.status == "running":
        measures = stop_run_of_trial(request, trial_id, f"trial finished as {body.outcome} by the {who}", who=who)
    return records.finish_trial(
        db, trial, outcome=body.outcome, completion_time_s=body.completion_time_s,
        collisions_count=body.collisions_count, collisions_duration_s=body.collisions_duration_s,
        wrong_movements=body.wrong_movements, measures=measures, who=who,
    )


@router.post("/trials/{trial_id}/interrupt", response_model=TrialOut, tags=["trials"],
             summary="Stop a running trial as interrupted, with the reason (it will be redone)")
def interrupt_trial(trial_id: int, body: TrialInterruptIn, db: SessionDep, who: WhoDep, request: Request) -> Trial:
    trial = get_or_404(db, Trial, trial_id)
    measures = None
    if trial.status == "running":
        measures = stop_run_of_trial(request, trial_id, f"trial interrupted by the {who}: {body.reason}", who=who)
    return records.interrupt_trial(db, trial, reason=body.reason, who=who, measures=measures)


@router.patch("/trials/{trial_id}", response_model=TrialOut, tags=["trials"],
              summary="Correct a finished trial's summary (audited, with a reason)")
def patch_trial(trial_id: int, body: TrialPatch, db: SessionDep, who: WhoDep) -> Trial:
    trial = get_or_404(db, Trial, trial_id)
    if trial.status == "running":
        raise ConflictError(f"trial {trial_id} is running; correct it after it ends")
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    if changes.get("completion_time_s") is not None and trial.ended_ns is not None:
        ran_s = (trial.ended_ns - trial.started_ns) / 1e9
        if changes["completion_time_s"] > ran_s:
            raise InvalidError(f"completion_time_s {changes['completion_time_s']:g} s is longer than trial "
                               f"{trial_id} ran ({ran_s:.3f} s on the station's clock)")
    records.correct_fields(db, trial, changes, who=who, reason=body.reason, allowed=tuple(changes))
    return trial


# -- breaks -------------------------------------------------------------------------------------------------
class BreakIn(StrictIn):
    task: Task
    interface: Interface
    phase: TrialPhase
    after_successes: int = Field(ge=1, le=10_000, description="The success count the break follows")
    duration_s: float | None = Field(None, ge=0, le=86_400,
                                     description="Prescribed length; default: the definition's")


class BreakOut(_Out):
    id: int
    subject_id: int
    task: str
    interface: str
    phase: str
    after_successes: int
    duration_s: float
    started_at: dt.datetime
    ended_at: dt.datetime | None


@router.post("/subjects/{subject_id}/breaks", status_code=201, response_model=BreakOut, tags=["trials"],
             summary="Start a prescribed break")
def start_break(subject_id: int, db: SessionDep, definition: DefinitionDep, who: WhoDep,
                body: BreakIn | None = None) -> Break:
    """Without a body, the break the protocol's next action says is due (the usual case)."""
    subject = get_or_404(db, Subject, subject_id)
    if records.running_trial(db, subject_id=subject_id) is not None:
        raise ConflictError("a trial is running; a break starts after it ends")
    if body is None:
        action = next_action(definition, subject_facts(db, subject))
        if action.kind != "break":
            raise ConflictError(f"no break is due for subject {subject_id}: the next action is {action.kind!r} "
                                f"({action.instruction}); give task, interface, phase and after_successes to "
                                "record another break")
        if action.started_at is not None:
            raise ConflictError(f"the due break is already running since {action.started_at.isoformat()}")
        after = int((action.reason or "").removeprefix("after_").removesuffix("_successes") or action.successes)
        body = BreakIn(task=action.task, interface=action.interface, phase=action.phase,
                       after_successes=after, duration_s=action.duration_s)
    duration = body.duration_s
    if duration is None:
        try:
            duration = definition.block(body.task, body.phase).break_s
        except KeyError as exc:
            raise InvalidError(f"the definition has no {body.task} block in phase {body.phase}") from exc
    row = Break(subject_id=subject_id, task=body.task, interface=body.interface, phase=body.phase,
                after_successes=body.after_successes, duration_s=duration)
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="breaks", row_id=row.id,
          new_value=f"{body.task}/{body.interface}/{body.phase} after {body.after_successes}, {duration:g} s")
    db.commit()
    return row


@router.post("/breaks/{break_id}/end", response_model=BreakOut, tags=["trials"], summary="End a break")
def end_break(break_id: int, db: SessionDep, who: WhoDep) -> Break:
    row = get_or_404(db, Break, break_id)
    if row.ended_at is not None:
        raise ConflictError(f"break {break_id} already ended")
    row.ended_at = utcnow()
    audit(db, who=who, action="update", table_name="breaks", row_id=row.id, field="ended_at",
          new_value=row.ended_at.isoformat())
    db.commit()
    return row


# -- events from people ---------------------------------------------------------------------------------------
class EventIn(StrictIn):
    type: PersonEventType = Field(description="eye_check_start / eye_check_stop (observer), wrong_movement "
                                              "(experimenter), note (anyone)")
    source: EventSource = "experimenter"
    subject_id: int | None = Field(None, description="Default: the subject of the only running trial")
    trial_id: int | None = Field(None, description="Default: the subject's (or the station's only) running trial")
    text: str | None = Field(None, max_length=5000, description="A note's text")
    payload: dict[str, Any] | None = None
    idempotency_key: str | None = Field(
        None, min_length=1, max_length=100,
        description="Client-chosen unique key: a retried post with the same key returns the first event "
                    "(also accepted as the Idempotency-Key header)")


@router.post("/events", status_code=201, response_model=EventOut, tags=["events"],
             summary="Record an eye check start/stop, a wrong movement or a note, on the server clock",
             responses={200: {"description": "A retry: the event recorded earlier under the same key"}})
def post_event(body: EventIn, db: SessionDep, response: Response, request: Request, who: WhoDep,
               idempotency_key: Annotated[str | None, Header(max_length=100)] = None) -> Event:
    key = body.idempotency_key or idempotency_key
    event, created = records.record_person_event(
        db, type=body.type, source=body.source, subject_id=body.subject_id, trial_id=body.trial_id,
        text=body.text, payload=body.payload, idempotency_key=key, task_clock_s=_task_clock_now(request),
        who=who if who != "experimenter" else body.source,
    )
    if not created:
        response.status_code = status.HTTP_200_OK
    return event


def _task_clock_now(request: Request) -> float | None:
    """The running task's clock now, from the loop's latest snapshot (100 Hz) advanced to this moment."""
    station = getattr(request.app.state, "station", None)
    teleop = getattr(station, "teleop", None)
    run = (teleop.snapshot() or {}).get("run") if teleop is not None else None
    if not run or run.get("clock_s") is None:
        return None
    clock = float(run["clock_s"])
    if clock > 0 and run.get("phase") == "running":  # the clock is going: add the time since the snapshot
        clock += max(0.0, (time.monotonic_ns() - int(teleop.snapshot().get("t_ns", 0))) / 1e9)
    return clock


@router.get("/events", response_model=list[EventOut], tags=["events"], summary="Events, oldest first")
def list_events(
    db: SessionDep,
    subject_id: int | None = None,
    trial_id: int | None = None,
    type: str | None = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Sequence[Event]:
    query = select(Event).order_by(Event.t_ns, Event.id)
    if subject_id is not None:
        query = query.where(Event.subject_id == subject_id)
    if trial_id is not None:
        query = query.where(Event.trial_id == trial_id)
    if type is not None:
        query = query.where(Event.type == type)
    return db.scalars(query.offset(offset).limit(limit)).all()


# -- questionnaire ----------------------------------------------------------------------------------------------
class QuestionnaireIn(StrictIn):
    interface: Interface
    answers: dict[str, Any] = Field(
        description='{"Q1": 1-5, "Q2": 1-5, "Q3": 1-5, "Q4": "none"|"some"|"a_lot", "Q4_text": "...", '
                    '"Q5": "not"|"tiring"|"very", "Q6": "not"|"tiring"|"very"}')


class QuestionnaireOut(_Out):
    id: int
    subject_id: int
    interface: str
    q1: int
    q2: int
    q3: int
    q4: int
    q4_text: str | None
    q5: int
    q6: int
    created_at: dt.datetime


@router.post("/subjects/{subject_id}/questionnaires", status_code=201, response_model=QuestionnaireOut,
             tags=["questionnaire"], summary="Submit the A3.6 questionnaire about one interface")
def submit_questionnaire(subject_id: int, body: QuestionnaireIn, db: SessionDep, definition: DefinitionDep,
                         who: WhoDep) -> QuestionnaireAnswer:
    get_or_404(db, Subject, subject_id)
    existing = db.scalars(select(QuestionnaireAnswer).where(
        QuestionnaireAnswer.subject_id == subject_id, QuestionnaireAnswer.interface == body.interface)).first()
    if existing is not None:
        raise ConflictError(f"subject {subject_id} already answered about {body.interface} (id {existing.id})")
    valid = validate_answers(definition, body.interface, body.answers)
    by_id = valid.by_id()
    missing = [q for q in ("Q1", "Q2", "Q3", "Q4", "Q5", "Q6") if q not in by_id]
    if missing:
        raise InvalidError(f"the definition's questionnaire lacks {missing}; the records expect Q1-Q6")
    row = QuestionnaireAnswer(
        subject_id=subject_id, interface=body.interface,
        **{q.lower(): by_id[q].score for q in ("Q1", "Q2", "Q3", "Q4", "Q5", "Q6")},
        q4_text=by_id["Q4"].text,
    )
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="questionnaire_answers", row_id=row.id,
          new_value=body.interface)
    db.commit()
    return row


@router.get("/subjects/{subject_id}/questionnaires", response_model=list[QuestionnaireOut],
            tags=["questionnaire"], summary="The subject's questionnaire answers")
def list_questionnaires(subject_id: int, db: SessionDep) -> Sequence[QuestionnaireAnswer]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(QuestionnaireAnswer).where(QuestionnaireAnswer.subject_id == subject_id)
                      .order_by(QuestionnaireAnswer.id)).all()


# -- audit log ----------------------------------------------------------------------------------------------------
class AuditOut(_Out):
    id: int
    at: dt.datetime
    who: str
    action: str
    table_name: str
    row_id: int | None
    field: str | None
    old_value: str | None
    new_value: str | None
    reason: str | None


@router.get("/audit", response_model=list[AuditOut], tags=["audit"], summary="The audit trail, oldest first")
def list_audit(
    db: SessionDep,
    table: str | None = None,
    row_id: int | None = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Sequence[Any]:
    return records.audit_entries(db, table_name=table, row_id=row_id, limit=limit, offset=offset)


# -- export -----------------------------------------------------------------------------------------------------------
class ExportList(BaseModel):
    files: list[str]
    zip: str
    codebook: str
    trial_samples: str = Field(description="one trial's samples as Parquet ({trial_id} in the path)")
    capture_samples: str = Field(description="one capture's samples as Parquet ({capture_id} in the path)")


@router.get("/export", response_model=ExportList, tags=["export"], summary="The files available")
def list_exports() -> ExportList:
    return ExportList(files=[f"/api/export/{n}.csv" for n in export.EXPORT_NAMES],
                      zip="/api/export/all.zip", codebook="/api/export/codebook.csv",
                      trial_samples="/api/export/trials/{trial_id}/samples.parquet",
                      capture_samples="/api/export/captures/{capture_id}/samples.parquet")


@router.get("/export/trials/{trial_id}/samples.parquet", tags=["export"], response_class=StreamingResponse,
            summary="One trial's samples as Parquet (time order; units in the schema metadata; streamed)")
def export_trial_samples(trial_id: int, db: SessionDep, engine: EngineDep) -> StreamingResponse:
    get_or_404(db, Trial, trial_id)
    return _parquet_response(export.iter_parquet(engine, trial_id=trial_id), f"trial_{trial_id}")


@router.get("/export/captures/{capture_id}/samples.parquet", tags=["export"],
            response_class=StreamingResponse,
            summary="One calibration capture's samples as Parquet (time order; units in the schema metadata)")
def export_capture_samples(capture_id: int, db: SessionDep, engine: EngineDep) -> StreamingResponse:
    get_or_404(db, CalibrationCapture, capture_id)
    return _parquet_response(export.iter_parquet(engine, capture_id=capture_id), f"capture_{capture_id}")


def _parquet_response(chunks: Any, name: str) -> StreamingResponse:
    return StreamingResponse(chunks, media_type="application/vnd.apache.parquet",
                             headers={"Content-Disposition": f'attachment; filename="{name}.parquet"'})


@router.get("/export/all.zip", tags=["export"], response_class=StreamingResponse,
            summary="Every table's CSV, codebook.csv and each trial's and capture's samples as Parquet in one "
                    "zip (streamed)")
def export_zip(engine: EngineDep) -> StreamingResponse:
    stamp = utcnow().strftime("%Y%m%dT%H%M%SZ")
    return StreamingResponse(export.iter_zip(engine), media_type="application/zip",
                             headers={"Content-Disposition": f'attachment; filename="station-{stamp}.zip"'})


@router.get("/export/codebook.csv", tags=["export"], response_class=StreamingResponse,
            summary="file, column, unit, meaning of every exported column")
def export_codebook() -> StreamingResponse:
    return _csv_response(export.iter_codebook(), "codebook")


@router.get("/export/{name}.csv", tags=["export"], response_class=StreamingResponse,
            summary="One table as CSV (UTF-8, streamed)")
def export_table(name: str, engine: EngineDep) -> StreamingResponse:
    if name not in export.EXPORT_NAMES:
        raise records.NotFoundError(f"no export named {name!r}; known: {', '.join(export.EXPORT_NAMES)}")
    return _csv_response(export.iter_csv(engine, name), name)


def _csv_response(chunks: Any, name: str) -> StreamingResponse:
    return StreamingResponse((c.encode("utf-8") for c in chunks), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})

