"""Breaks: the prescribed rests between successes, started and ended.

Why without a body: the usual break is the one the protocol's next action says is due, so
app.db.records.start_break works it out from the records; a body records another one.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import BreakIn, BreakOut
from app.auth.deps import Authorized
from app.db import records
from app.db.models import Break
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/breaks", status_code=201, response_model=BreakOut, tags=["trials"],
             summary="Start a prescribed break")
def start_break(subject_id: int, db: SessionDep, definition: DefinitionDep, who: WhoDep,
                body: BreakIn | None = None) -> Break:
    """Without a body, the break the protocol's next action says is due (the usual case)."""
    spec = None if body is None else records.BreakSpec(**body.model_dump())
    return records.start_break(db, definition=definition, subject_id=subject_id, spec=spec, who=who)


@router.post("/breaks/{break_id}/end", response_model=BreakOut, tags=["trials"], summary="End a break")
def end_break(break_id: int, db: SessionDep, who: WhoDep) -> Break:
    return records.end_break(db, get_or_404(db, Break, break_id), who=who)
