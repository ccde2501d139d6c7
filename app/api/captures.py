"""Calibration captures: started and finished around the station's sample tagging; diagonals skipped.

Why the route still holds the capture recorder: the follower that tags the pedal's samples is the
station's, told after the commit that a capture begins and at the stamp (before the commit) that it
ends; the rows themselves are written by app.db.records.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep, capture_recorder
from app.api.schemas import CaptureFinishIn, CaptureIn, CaptureOut, EventOut, SkipIn
from app.auth.deps import Authorized
from app.db import records
from app.db.blocks import count_samples
from app.db.models import CalibrationCapture, Event, Subject
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/captures", status_code=201, response_model=CaptureOut,
             tags=["calibration"], summary="Start a calibration capture; the station tags samples with its id")
def start_capture(subject_id: int, body: CaptureIn, db: SessionDep, who: WhoDep,
                  definition: DefinitionDep, request: Request) -> CalibrationCapture:
    row = records.start_capture(db, definition=definition, subject_id=subject_id, interface=body.interface,
                                direction=body.direction, repetition=body.repetition, session_id=body.session_id,
                                who=who)
    if (follower := capture_recorder(request, row.interface)) is not None:
        follower.begin(row.id, row.started_ns)  # after the commit: the capture exists before a sample is its
    return row


@router.post("/captures/{capture_id}/finish", response_model=CaptureOut, tags=["calibration"],
             summary="End a capture as completed (counts for the protocol) or discarded")
def finish_capture(capture_id: int, body: CaptureFinishIn, db: SessionDep, who: WhoDep,
                   request: Request) -> CaptureOut:
    row = get_or_404(db, CalibrationCapture, capture_id)
    follower = capture_recorder(request, row.interface)
    # the follower is told at the stamp, before the commit: no later sample gets into the capture
    records.finish_capture(db, row, status=body.status, who=who,
                           on_stamp=None if follower is None else follower.end)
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


@router.post("/subjects/{subject_id}/diagonals/skip", response_model=EventOut, tags=["calibration"],
             summary="Skip the optional diagonal captures (recorded as an event)")
def skip_diagonals(subject_id: int, body: SkipIn, db: SessionDep, who: WhoDep) -> Event:
    return records.skip_diagonals(db, subject_id=subject_id, reason=body.reason, who=who)
