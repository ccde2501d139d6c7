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

from app.api.deps import RecordErrorRoute, SessionDep, WhoDep
from app.auth import accounts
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


class ScreenPassOut(BaseModel):
    id: int
    subject_id: int
    link: str  # the path to open on the subject's monitor, once: /screen/<code>
    expires_at: dt.datetime


class ScreenPassesEnded(BaseModel):
    ended: list[int]


@router.post("/subjects/{subject_id}/screen-pass", response_model=ScreenPassOut, status_code=201,
             summary="A sign-in for the subject's monitor: that subject's screen only (its one-time link)")
def make_screen_pass(subject_id: int, db: SessionDep, who: WhoDep) -> ScreenPassOut:
    """The link signs the browser that opens it in for this subject's screen, its questionnaire and the
    e-stop, nothing else, for a study day at most; it replaces (ends) any earlier pass of the subject."""
    subject = get_or_404(db, Subject, subject_id)
    row, code = accounts.open_screen_pass(db, subject, who=who)
    return ScreenPassOut(id=row.id, subject_id=subject_id, link=f"/screen/{code}", expires_at=row.expires_at)


@router.post("/subjects/{subject_id}/screen-pass/end", response_model=ScreenPassesEnded,
             summary="End the subject's screen pass: the monitor is signed out at its next request")
def end_screen_pass(subject_id: int, db: SessionDep, who: WhoDep) -> ScreenPassesEnded:
    get_or_404(db, Subject, subject_id)
    ended = accounts.end_screen_passes(db, subject_id, who=who, why="ended on the console")
    return ScreenPassesEnded(ended=ended)
