"""Sessions: a day's sitting of one subject, opened and closed.

Why apart: trials and captures default to the open session's id and day, so one open session per
subject is the rule app.db.records.start_session keeps; the route only parses and answers.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import SessionIn, SessionOut
from app.auth.deps import Authorized
from app.db import records
from app.db.models import StudySession, Subject
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/sessions", status_code=201, response_model=SessionOut, tags=["sessions"],
             summary="Open a day's session (one open session per subject)")
def start_session(subject_id: int, body: SessionIn, db: SessionDep, who: WhoDep,
                  definition: DefinitionDep) -> StudySession:
    return records.start_session(db, definition=definition, subject_id=subject_id, day=body.day,
                                 phase=body.phase, who=who)


@router.post("/sessions/{session_id}/end", response_model=SessionOut, tags=["sessions"], summary="Close a session")
def end_session(session_id: int, db: SessionDep, who: WhoDep) -> StudySession:
    return records.end_session(db, get_or_404(db, StudySession, session_id), who=who)


@router.get("/subjects/{subject_id}/sessions", response_model=list[SessionOut], tags=["sessions"],
            summary="The subject's sessions")
def list_sessions(subject_id: int, db: SessionDep) -> Sequence[StudySession]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(StudySession).where(StudySession.subject_id == subject_id)
                      .order_by(StudySession.id)).all()
