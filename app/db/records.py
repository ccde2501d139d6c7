"""Writes and reads of the study records that the API and the recorder share.

Why a layer under the routes: the routes stay a few lines each (parse, call, shape), the recorder and
the routes write events through the same idempotent :func:`create_event`, and every correction of an
existing record leaves an audit row in the same transaction. Functions take a Session and keyword-only
options; they raise :class:`RecordError` subclasses that the API turns into 404 / 409 / 422.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db.models import (
    AuditLog,
    Base,
    CalibrationCapture,
    Event,
    MappingModel,
    Subject,
    Trial,
    audit,
    utcnow,
)

if TYPE_CHECKING:
    from app.teleop import RunResult  # the loop's result, read by attribute: the records never run a loop

logger = logging.getLogger(__name__)
M = TypeVar("M", bound=Base)

EYE_CHECK_START = "eye_check_start"
EYE_CHECK_STOP = "eye_check_stop"
WRONG_MOVEMENT = "wrong_movement"
NOTE = "note"
PERSON_EVENT_TYPES = (EYE_CHECK_START, EYE_CHECK_STOP, WRONG_MOVEMENT, NOTE)
WRONG_HIT = "wrong_hit"  # the simulation's, recorded by the loop as it happens
COLLISION = "collision"
TOOL_OF_TASK = {"peg": "pin", "wire": "ring"}  # A3.4.1: the pin on the peg board; A3.4.2: the ring


class RecordError(Exception):
    """A request the records cannot satisfy; ``message`` is for the person who sent it."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFoundError(RecordError):
    pass


class ConflictError(RecordError):
    pass


class InvalidError(RecordError):
    pass


def get_or_404(session: Session, model: type[M], row_id: int) -> M:
    row = session.get(model, row_id)
    if row is None:
        raise NotFoundError(f"{model.__tablename__} id {row_id} not found")
    return row


# -- events ---------------------------------------------------------------------------------------------
def create_event(
    session: Session,
    *,
    type: str,
    source: str,
    t_ns: int | None = None,
    at: dt.datetime | None = None,
    subject_id: int | None = None,
    trial_id: int | None = None,
    capture_id: int | None = None,
    payload: dict[str, Any] | None = None,
    idempotency_key: str | None = None,
    task_clock_s: float | None = None,
    same_payload: bool = False,
) -> tuple[Event, bool]:
    """Add an event (flushed, not committed); with a known ``idempotency_key`` return the first one.

    Returns ``(event, created)``. A key reused for a different type/source (or, with ``same_payload``,
    a different payload) is a conflict. The subject is taken from the trial or capture when not given,
    so every event says whose it is.
    """
    if idempotency_key is not None:
        existing = session.scalars(select(Event).where(Event.idempotency_key == idempotency_key)).first()
        if existing is not None:
            if existing.type != type or existing.source != source:
                raise ConflictError(
                    f"idempotency key {idempotency_key!r} was already used for a {existing.source} "
                    f"{existing.type!r} event (id {existing.id})"
                )
            if same_payload and (existing.payload or None) != (payload or None):
                raise ConflictError(
                    f"idempotency key {idempotency_key!r} was already used for event {existing.id} with "
                    "different content; a retry must repeat the first post exactly, a new event needs a new key"
                )
            return existing, False
    if subject_id is None and trial_id is not None:
        subject_id = session.scalar(select(Trial.subject_id).where(Trial.id == trial_id))
    if subject_id is None and capture_id is not None:
        subject_id = session.scalar(select(CalibrationCapture.subject_id).where(CalibrationCapture.id == capture_id))
    now_ns, now_at = time.monotonic_ns(), utcnow()
    if t_ns is None:
        t_ns = now_ns
    if at is None:  # the wall clock of the moment t_ns, not of this write
        at = now_at - dt.timedelta(microseconds=(now_ns - t_ns) / 1000)
    event = Event(
        type=type,
        source=source,
        t_ns=t_ns,
        at=at,
        subject_id=subject_id,
        trial_id=trial_id,
        capture_id=capture_id,
        payload=payload,
        idempotency_key=idempotency_key,
        task_clock_s=task_clock_s,
    )
    session.add(event)
    session.flush()
    return event, True


def running_trial(session: Session, *, subject_id: int | None = None) -> Trial | None:
    """The subject's running trial; without a subject, the station's only running trial (if just one)."""
    query = select(Trial).where(Trial.status == "running")
    if subject_id is not None:
        query = query.where(Trial.subject_id == subject_id)
    trials = session.scalars(query.limit(2)).all()
    return trials[0] if len(trials) == 1 else None


def running_capture(session: Session, *, subject_id: int | None = None) -> CalibrationCapture | None:
    """The running calibration capture (of the subject, or the station's only one): samples go to it."""
    query = select(CalibrationCapture).where(CalibrationCapture.status == "running")
    if subject_id is not None:
        query = query.where(CalibrationCapture.subject_id == subject_id)
    captures = session.scalars(query.limit(2)).all()
    return captures[0] if len(captures) == 1 else None


@dataclass(frozen=True, slots=True)
class EventSummary:
    """A trial's figures that people record as events (A3.4: eye checks, wrong movements)."""

    eye_checks_count: int
    eye_checks_duration_s: float
    wrong_movements: int
    eye_check_open: bool  # a start without its stop yet


def summarise_events(events: Iterable[Event], *, end_ns: int | None) -> EventSummary:
    """Count eye checks and wrong movements of one trial from its events, in time order.

    A start opens an eye check, the next stop closes it (a repeated start while one is open is the same
    look, pressed twice; a stop with nothing open is ignored). A look still open at the trial's end is
    closed at ``end_ns`` (or left open, unmeasured, when the trial is still running).
    """
    count = 0
    duration_ns = 0
    wrong = 0
    open_since: int | None = None
    for event in sorted(events, key=lambda e: (e.t_ns, e.id or 0)):
        if event.type == EYE_CHECK_START and open_since is None:
            count += 1
            open_since = event.t_ns
        elif event.type == EYE_CHECK_STOP and open_since is not None:
            duration_ns += max(0, event.t_ns - open_since)
            open_since = None
        elif event.type == WRONG_MOVEMENT:
            wrong += 1
    still_open = open_since is not None
    if open_since is not None and end_ns is not None:
        duration_ns += max(0, end_ns - open_since)
        still_open = False
    return EventSummary(count, duration_ns / 1e9, wrong, still_open)


def refresh_trial_summary(session: Session, trial: Trial) -> EventSummary:
    """Recompute the trial's event-derived figures from its events (live while running, final at the end)."""
    events = session.scalars(select(Event).where(Event.trial_id == trial.id)).all()
    summary = summarise_events(events, end_ns=trial.ended_ns)
    trial.eye_checks_count = summary.eye_checks_count
    trial.eye_checks_duration_s = summary.eye_checks_duration_s
    trial.wrong_movements = summary.wrong_movements
    return summary


def record_person_event(
    session: Session,
    *,
    type: str,
    source: str,
    subject_id: int | None,
    trial_id: int | None,
    text: str | None,
    payload: dict[str, Any] | None,
    idempotency_key: str | None,
    task_clock_s: float | None = None,
    who: str | None = None,
) -> tuple[Event, bool]:
    """An event from the experimenter or the observer, on the server clock, attached to the right trial.

    Without a trial id the event goes to the subject's running trial, or, without a subject, to the
    station's only running trial (the observer's tablet knows neither). Committed here.
    """
    if type not in PERSON_EVENT_TYPES:
        raise InvalidError(f"event type {type!r} is not one of {', '.join(PERSON_EVENT_TYPES)}")
    if type == NOTE and not (text and text.strip()):
        raise InvalidError("a note needs a non-empty 'text'")
    body = dict(payload or {})
    if text is not None:
        body["text"] = text
    if idempotency_key is not None:
        existing = session.scalars(select(Event).where(Event.idempotency_key == idempotency_key)).first()
        if existing is not None:
            return create_event(session, type=type, source=source, idempotency_key=idempotency_key,
                                payload=body or None, same_payload=True)
    t_ns = time.monotonic_ns()  # the server clock, the same one the samples carry
    if subject_id is not None:
        get_or_404(session, Subject, subject_id)
    trial: Trial | None
    if trial_id is not None:
        trial = get_or_404(session, Trial, trial_id)
        if subject_id is not None and trial.subject_id != subject_id:
            raise InvalidError(f"trial {trial_id} belongs to subject {trial.subject_id}, not {subject_id}")
    else:
        trial = running_trial(session, subject_id=subject_id)
    if type != NOTE:
        # An eye check or a wrong movement is a measure of a trial (A3.4): one outside a running trial
        # would count for nothing, so it is refused rather than stored where no analysis looks.
        if trial is None:
            whose = f"subject {subject_id}" if subject_id is not None else "the station"
            raise ConflictError(f"{type} needs a running trial and {whose} has none (start the trial first, "
                                "or give its trial_id)")
        if trial.status != "running":
            raise ConflictError(f"trial {trial.id} is {trial.status}; {type} is recorded during a running trial "
                                "(correct a finished trial with PATCH /api/trials/{id}, with a reason)")
    if trial is not None:
        subject_id = trial.subject_id
    try:
        event, created = create_event(
            session, type=type, source=source, t_ns=t_ns, subject_id=subject_id,
            trial_id=trial.id if trial is not None else None, payload=body or None,
            idempotency_key=idempotency_key, task_clock_s=task_clock_s,
        )
        if created:
            audit(session, who=who or source, action="create", table_name="events", row_id=event.id,
                  new_value=type, reason=None if trial is None else f"trial {trial.id}")
        if created and trial is not None and type != NOTE:
            refresh_trial_summary(session, trial)
        session.commit()
    except IntegrityError:
        # Two posts with the same key at once: the other one won; answer with its event.
        session.rollback()
        if idempotency_key is None:
            raise
        return create_event(session, type=type, source=source, idempotency_key=idempotency_key,
                            payload=body or None, same_payload=True)
    return event, created


# -- trials ---------------------------------------------------------------------------------------------
def next_trial_index(session: Session, *, subject_id: int, task: str, interface: str, phase: str) -> int:
    current = session.scalar(
        select(func.max(Trial.index)).where(
            Trial.subject_id == subject_id, Trial.task == task, Trial.interface == interface,
            Trial.phase == phase,
        )
    )
    return int(current or 0) + 1


def start_trial(
    session: Session,
    *,
    subject_id: int,
    task: str,
    interface: str,
    phase: str,
    index: int | None = None,
    arrangement_index: int | None = None,
    day: int | None = None,
    session_id: int | None = None,
    foot: str | None = None,
    who: str = "experimenter",
) -> Trial:
    """Start a trial now (committed). 409 when the subject already has one running or the slot is taken.

    ``foot``: the foot on the interface (A3.1: the subject's dominant leg), kept with the trial."""
    get_or_404(session, Subject, subject_id)
    current = running_trial(session, subject_id=subject_id)
    if current is not None:
        raise ConflictError(
            f"subject {subject_id} already has trial {current.id} running; finish or interrupt it first"
        )
    if index is None:
        index = next_trial_index(session, subject_id=subject_id, task=task, interface=interface, phase=phase)
    else:
        taken = session.scalars(
            select(Trial).where(
                Trial.subject_id == subject_id, Trial.task == task, Trial.interface == interface,
                Trial.phase == phase, Trial.index == index,
            )
        ).first()
        if taken is not None:
            raise ConflictError(f"trial {task}/{interface}/{phase} #{index} already exists (id {taken.id})")
    trial = Trial(
        subject_id=subject_id, session_id=session_id, task=task, interface=interface, phase=phase,
        index=index, arrangement_index=arrangement_index, day=day, status="running", foot=foot,
        tool=TOOL_OF_TASK.get(task), started_ns=time.monotonic_ns(), started_at=utcnow(),
    )
    session.add(trial)
    session.flush()
    audit(session, who=who, action="create", table_name="trials", row_id=trial.id, new_value="running")
    session.commit()
    return trial


@dataclass(frozen=True, slots=True)
class RunMeasures:
    """What a run of the control loop measured for its trial, up to when it ended (however it ended)."""

    status: str  # the run's own end: completed, stopped or interrupted
    ended_ns: int
    sim_wrong_hits: int | None  # peg: the simulation's wrong-area hits
    collisions_count: int | None  # wire: ring-wire contacts
    collisions_duration_s: float | None
    completion_time_s: float | None
    payload: dict[str, Any]  # the run_result event's payload (the whole scoring result)


def attach_run_measures(session: Session, trial: Trial, measures: RunMeasures, *, who: str = "station") -> None:
    """Put a run's measures on its trial (audited) and record its run_result event (not committed).

    The conductor's ``wrong_movements`` is never touched: the simulation's count has its own column.
    """
    changes = {"sim_wrong_hits": measures.sim_wrong_hits, "collisions_count": measures.collisions_count,
               "collisions_duration_s": measures.collisions_duration_s}
    for name, value in changes.items():
        if value is None or getattr(trial, name) == value:
            continue
        audit(session, who=who, action="update", table_name="trials", row_id=trial.id, field=name,
              old_value=getattr(trial, name), new_value=value, reason=f"measured by the run ({measures.status})")
        setattr(trial, name, value)
    create_event(session, type="run_result", source="station", t_ns=measures.ended_ns, trial_id=trial.id,
                 subject_id=trial.subject_id, payload=measures.payload)


def measures_from_events(session: Session, trial: Trial, *, status: str) -> RunMeasures | None:
    """What the loop recorded live for a trial whose run never reported (the station died): the wrong
    hits and collisions are events written as they happened; None when it has none of them."""
    events = session.scalars(select(Event).where(Event.trial_id == trial.id,
                                                 Event.type.in_((WRONG_HIT, COLLISION)))).all()
    if not events:
        return None
    hits = [e for e in events if e.type == WRONG_HIT]
    collisions = [e for e in events if e.type == COLLISION]
    peg = trial.task == "peg"
    return RunMeasures(
        status=status, ended_ns=max(e.t_ns for e in events), sim_wrong_hits=len(hits) if peg else None,
        collisions_count=None if peg else len(collisions),
        collisions_duration_s=None if peg else sum(float((e.payload or {}).get("duration_s") or 0.0)
                                                  for e in collisions),
        completion_time_s=None, payload={"status": status, "from_events": True},
    )


def _check_completion_time(trial: Trial, completion_time_s: float | None) -> None:
    if completion_time_s is None:
        return
    ran_s = (trial.ended_ns - trial.started_ns) / 1e9
    if completion_time_s > ran_s:
        raise InvalidError(f"completion_time_s {completion_time_s:g} s is longer than trial {trial.id} ran "
                           f"({ran_s:.3f} s on the station's clock); the task time lies inside the trial")


def finish_trial(
    session: Session,
    trial: Trial,
    *,
    outcome: str,
    completion_time_s: float | None,
    collisions_count: int | None = None,
    collisions_duration_s: float | None = None,
    wrong_movements: int | None = None,
    measures: RunMeasures | None = None,
    who: str = "experimenter",
) -> Trial:
    """End a running trial as completed (a success) or failed, with its summary (committed).

    ``wrong_movements`` is the conductor's count when given by hand (it corrects the count of their
    presses, audited); ``measures`` is what the loop's run measured; values given by hand win over it.
    """
    if trial.status != "running":
        raise ConflictError(f"trial {trial.id} is {trial.status}, not running")
    trial.ended_ns = time.monotonic_ns()
    trial.ended_at = utcnow()
    if measures is None or completion_time_s is not None:
        _check_completion_time(trial, completion_time_s)
    summary = refresh_trial_summary(session, trial)
    if measures is not None:
        attach_run_measures(session, trial, measures)
        if completion_time_s is None:
            completion_time_s = measures.completion_time_s
    if wrong_movements is not None and wrong_movements != summary.wrong_movements:
        audit(
            session, who=who, action="update", table_name="trials", row_id=trial.id, field="wrong_movements",
            old_value=summary.wrong_movements, new_value=wrong_movements,
            reason="conductor's count given at finish differs from their presses",
        )
        trial.wrong_movements = wrong_movements
    trial.status = outcome
    trial.completion_time_s = completion_time_s
    for name, value in (("collisions_count", collisions_count), ("collisions_duration_s", collisions_duration_s)):
        if value is not None and getattr(trial, name) != value:
            if measures is not None:  # a value given by hand replaces what the run measured: say so
                audit(session, who=who, action="update", table_name="trials", row_id=trial.id, field=name,
                      old_value=getattr(trial, name), new_value=value, reason="given at finish over the run's")
            setattr(trial, name, value)
    audit(
        session, who=who, action="update", table_name="trials", row_id=trial.id, field="status",
        old_value="running", new_value=outcome,
    )
    session.commit()
    return trial


def interrupt_trial(session: Session, trial: Trial, *, reason: str, who: str = "experimenter",
                    measures: RunMeasures | None = None) -> Trial:
    """End a running trial as interrupted (it will be redone), keeping what its run measured (committed)."""
    if trial.status != "running":
        raise ConflictError(f"trial {trial.id} is {trial.status}, not running")
    trial.ended_ns = time.monotonic_ns()
    trial.ended_at = utcnow()
    refresh_trial_summary(session, trial)
    if measures is not None:
        attach_run_measures(session, trial, measures)
    trial.status = "interrupted"
    trial.interrupted_reason = reason
    audit(
        session, who=who, action="update", table_name="trials", row_id=trial.id, field="status",
        old_value="running", new_value="interrupted", reason=reason,
    )
    session.commit()
    return trial


def record_layout(session: Session, trial: Trial, *, wire_path: str | None, start_plate: str | None,
                  finish_plate: str | None, tool: str | None, arrangement_index: int | None = None) -> None:
    """The board a trial runs on, as the loop set it up (committed; audited, the station decided it)."""
    for name, value in (("arrangement_index", arrangement_index), ("wire_path", wire_path),
                        ("start_plate", start_plate), ("finish_plate", finish_plate), ("tool", tool)):
        if value is not None and getattr(trial, name) != value:
            audit(session, who="station", action="update", table_name="trials", row_id=trial.id, field=name,
                  old_value=getattr(trial, name), new_value=value, reason="set up by the run")
            setattr(trial, name, value)
    session.commit()


def activate_model(session: Session, model: MappingModel, *, who: str, reason: str | None = None) -> bool:
    """Make ``model`` its subject's mapping in use: the one place models are (de)activated, audited both
    ways (not committed). False when it already was the active one."""
    others = session.scalars(select(MappingModel).where(
        MappingModel.subject_id == model.subject_id, MappingModel.active.is_(True),
        MappingModel.id != model.id)).all()
    for other in others:
        other.active = False
        audit(session, who=who, action="update", table_name="mapping_models", row_id=other.id, field="active",
              old_value=True, new_value=False, reason=f"model {model.id} activated")
    if model.active:
        return False
    model.active = True
    audit(session, who=who, action="update", table_name="mapping_models", row_id=model.id, field="active",
          old_value=False, new_value=True, reason=reason)
    return True


def correct_fields(
    session: Session, row: Base, changes: dict[str, Any], *, who: str, reason: str, allowed: Sequence[str]
) -> list[str]:
    """Apply corrections to an existing row, one audit entry per changed field (committed)."""
    unknown = sorted(set(changes) - set(allowed))
    if unknown:
        raise InvalidError(f"fields {unknown} cannot be corrected; allowed: {list(allowed)}")
    if not reason.strip():
        raise InvalidError("a correction needs a reason")
    changed = []
    for name, value in changes.items():
        old = getattr(row, name)
        if old == value:
            continue
        setattr(row, name, value)
        audit(
            session, who=who, action="update", table_name=row.__tablename__, row_id=row.id,  # type: ignore[attr-defined]
            field=name, old_value=old, new_value=value, reason=reason,
        )
        changed.append(name)
    session.commit()
    return changed


def audit_entries(
    session: Session, *, table_name: str | None, row_id: int | None, limit: int, offset: int
) -> Sequence[AuditLog]:
    query = select(AuditLog).order_by(AuditLog.id)
    if table_name is not None:
        query = query.where(AuditLog.table_name == table_name)
    if row_id is not None:
        query = query.where(AuditLog.row_id == row_id)
    return session.scalars(query.offset(offset).limit(limit)).all()


# --- runs that ended on the loop -------------------------------------------------------------------------


def jsonable(v: Any) -> Any:
    """A run's result (dataclasses, numpy scalars, tuples) as plain JSON values; anything else as its str."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if hasattr(v, "__dataclass_fields__"):
        return jsonable({f: getattr(v, f) for f in v.__dataclass_fields__})
    if isinstance(v, float | int | str | bool) or v is None:
        return v
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


def run_measures(result: RunResult) -> RunMeasures:
    """What a finished run measured, as the records take it (wrong hits and collisions are already
    events, written as they happened; these are the counts and the whole result for run_result)."""
    r = result.result
    peg = result.spec.task == "peg"
    return RunMeasures(
        status=result.status, ended_ns=result.ended_ns,
        sim_wrong_hits=int(r.get("n_wrong_hits", len(r.get("wrong_hits", ())))) if peg else None,
        collisions_count=None if peg else int(r.get("collisions", 0)),
        collisions_duration_s=None if peg else float(r.get("collision_time_s", 0.0)),
        completion_time_s=r.get("completion_time_s"),
        payload={"status": result.status, "run_kind": result.spec.kind, "path_length_mm": result.path_length_mm,
                 "started_ns": result.started_ns, "result": jsonable(r)},
    )


def record_run_result(session: Session, trial_id: int, result: RunResult) -> None:
    """Write a run that ended by itself (scored, practice time over, stop, e-stop, error) into its trial."""
    trial = session.get(Trial, trial_id)
    if trial is None or trial.status != "running":
        logger.warning("run result for trial %s ignored: the trial is %s", trial_id,
                       "missing" if trial is None else trial.status)
        return
    r = result.result
    measures = run_measures(result)
    who = str(r.get("stopped_by") or "station")
    if result.status != "completed":
        interrupt_trial(session, trial, reason=str(r.get("stop_reason") or result.status), who=who,
                        measures=measures)
        return
    if result.spec.kind == "practice":
        finish_trial(session, trial, outcome="completed", completion_time_s=None, measures=measures,
                     who="station")
        return
    finish_trial(session, trial, outcome="completed" if r.get("success", True) else "failed",
                 completion_time_s=None, measures=measures, who="station")
