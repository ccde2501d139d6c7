"""Trials: started now, finished or interrupted (the station's run stopped first), corrected.

Why the stop is here: a trial the loop is running must stop with its record, so the route asks the
run routes to stop it (runs.stop_run_of_trial) and hands its measures to app.db.records.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from fastapi import APIRouter, Request
from sqlalchemy import select

from app.api.deps import DefinitionDep, FreeSpace, RecordErrorRoute, SessionDep, WhoDep
from app.api.runs import stop_run_of_trial
from app.api.schemas import TrialFinishIn, TrialIn, TrialInterruptIn, TrialOut, TrialPatch
from app.auth.deps import Authorized
from app.db import records
from app.db.facts import subject_facts
from app.db.models import Subject, Trial
from app.db.records import InvalidError, get_or_404
from app.study import next_action

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/trials", status_code=201, response_model=TrialOut, tags=["trials"],
             summary="Start a trial now (409 when the subject already has one running)",
             dependencies=[FreeSpace])  # 507 below STATION_MIN_FREE_MB
def start_trial(subject_id: int, body: TrialIn, db: SessionDep, definition: DefinitionDep,
                who: WhoDep) -> Trial:
    subject = get_or_404(db, Subject, subject_id)
    records.check_day(definition, body.day)
    if body.arrangement_index is not None and body.task == "peg":
        n = definition.tasks.peg.arrangements
        if body.arrangement_index >= n:
            raise InvalidError(f"arrangement_index {body.arrangement_index}: study {definition.name!r} has "
                               f"{n} peg arrangements (0..{n - 1})")
    opened = records.open_session(db, subject_id)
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
        why = f": {body.reason}" if body.reason else ""
        measures = stop_run_of_trial(request, trial_id, f"trial finished as {body.outcome} by the {who}{why}", who=who)
    return records.finish_trial(
        db, trial, outcome=body.outcome, completion_time_s=body.completion_time_s,
        collisions_count=body.collisions_count, collisions_duration_s=body.collisions_duration_s,
        wrong_movements=body.wrong_movements, measures=measures, who=who, reason=body.reason,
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
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    return records.correct_trial(db, get_or_404(db, Trial, trial_id), changes, who=who, reason=body.reason)
