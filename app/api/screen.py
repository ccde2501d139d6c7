"""What is running for a subject right now, with the station's clock: the countdowns of the subject screen.

Why a route of its own: the subject's monitor shows the countdowns the subject must follow (a capture's
rest or its get-ready and hold, a practice, a break) and they must run on the same clock as the record, not
on the page's. The capture's phases and their seconds come from the next action (``station.captureSteps``
in web/static/station.js turns them into the steps the console counts down too); where they start comes
from here: the running capture's and trial's ``started_at`` and the station's ``now``, both from the
records' one wall clock (``utcnow``), so the page counts from the difference and no clock skew between the
subject's screen and the station enters.
"""

from __future__ import annotations

import datetime as dt
import logging

from fastapi import APIRouter
from pydantic import BaseModel

from app.api.deps import RecordErrorRoute, SessionDep
from app.auth.deps import Authorized
from app.db import records
from app.db.models import Subject, utcnow
from app.db.records import get_or_404

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api", tags=["subject screen"], route_class=RecordErrorRoute, dependencies=[Authorized])


class RunningCapture(BaseModel):
    id: int
    interface: str
    direction: str
    repetition: int
    started_at: dt.datetime


class RunningTrial(BaseModel):
    id: int
    task: str
    interface: str
    phase: str
    started_at: dt.datetime | None


class RunningOut(BaseModel):
    now: dt.datetime
    capture: RunningCapture | None
    trial: RunningTrial | None


@router.get("/subjects/{subject_id}/running", response_model=RunningOut,
            summary="The subject's running capture and trial, with the station's clock (subject screen)")
def running(subject_id: int, db: SessionDep) -> RunningOut:
    get_or_404(db, Subject, subject_id)
    cap = records.running_capture(db, subject_id=subject_id)
    trial = records.running_trial(db, subject_id=subject_id)
    return RunningOut(
        now=utcnow(),
        capture=RunningCapture(id=cap.id, interface=cap.interface, direction=cap.direction,
                               repetition=cap.repetition, started_at=cap.started_at) if cap else None,
        trial=RunningTrial(id=trial.id, task=trial.task, interface=trial.interface, phase=trial.phase,
                           started_at=trial.started_at) if trial else None,
    )
