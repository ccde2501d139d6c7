"""The observer's one read: which trial is running, its eye checks so far, and whether the e-stop is
latched (all the tablet shows)."""

from __future__ import annotations

import datetime as dt

from fastapi import APIRouter, Request
from pydantic import BaseModel
from sqlalchemy import select

from app.api.deps import RecordErrorRoute, SessionDep
from app.auth.deps import Authorized
from app.db import records
from app.db.models import Event, Subject

router = APIRouter(prefix="/api/observer", tags=["observer"], route_class=RecordErrorRoute, dependencies=[Authorized])


class ObserverTrialOut(BaseModel):
    running: bool
    trial_id: int | None = None
    subject_code: str | None = None
    task: str | None = None
    interface: str | None = None
    phase: str | None = None
    index: int | None = None
    started_at: dt.datetime | None = None
    eye_checks_count: int = 0
    looking: bool = False
    """An eye check is open: its start is recorded and its stop is not."""
    estop: bool = False
    """The e-stop is latched: the arm is stopped until the experimenter releases it."""


@router.get("/trial", response_model=ObserverTrialOut, summary="The running trial and its eye checks")
def observer_trial(db: SessionDep, request: Request) -> ObserverTrialOut:
    teleop = getattr(getattr(request.app.state, "station", None), "teleop", None)  # none on a routers-only app
    estop = bool(teleop.snapshot().get("safety", {}).get("estop")) if teleop is not None else False
    trial = records.running_trial(db)
    if trial is None:
        return ObserverTrialOut(running=False, estop=estop)
    last = db.scalars(select(Event).where(Event.trial_id == trial.id,
                                          Event.type.in_(("eye_check_start", "eye_check_stop")))
                      .order_by(Event.t_ns.desc(), Event.id.desc()).limit(1)).first()
    subject = db.get(Subject, trial.subject_id)
    assert subject is not None  # trials.subject_id is a foreign key to subjects
    return ObserverTrialOut(running=True, trial_id=trial.id, subject_code=subject.code, task=trial.task, interface=trial.interface, phase=trial.phase,
        index=trial.index, started_at=trial.started_at, eye_checks_count=trial.eye_checks_count or 0,
        looking=last is not None and last.type == "eye_check_start", estop=estop)
