"""The dominant leg (A3.2): kicks, self-report and backup test.

Why apart: the result is app.study's rule applied by app.db.records once every kick and the
self-report are in; the answer adds whether the backup test is still needed to decide.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import DominantLegIn, DominantLegOut, KickIn
from app.auth.deps import Authorized
from app.db import records
from app.db.models import DominantLegResult, Subject
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


def _leg_out(row: DominantLegResult, needs_backup: bool) -> DominantLegOut:
    out = DominantLegOut.model_validate(row)
    out.needs_backup = needs_backup
    return out


@router.post("/subjects/{subject_id}/dominant-leg/kicks", response_model=DominantLegOut, tags=["dominant leg"],
             summary="Record the leg of the next kick (A3.2: 3 kicks)")
def add_kick(subject_id: int, body: KickIn, db: SessionDep, definition: DefinitionDep,
             who: WhoDep) -> DominantLegOut:
    return _leg_out(*records.add_kick(db, definition=definition, subject_id=subject_id, leg=body.leg, who=who))


@router.put("/subjects/{subject_id}/dominant-leg", response_model=DominantLegOut, tags=["dominant leg"],
            summary="Record the self-report and the backup test; the result follows app.study's rule")
def put_dominant_leg(subject_id: int, body: DominantLegIn, db: SessionDep, definition: DefinitionDep,
                     who: WhoDep) -> DominantLegOut:
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    return _leg_out(*records.put_dominant_leg(db, definition=definition, subject_id=subject_id, changes=changes,
                                              reason=body.reason, who=who))


@router.get("/subjects/{subject_id}/dominant-leg", response_model=DominantLegOut, tags=["dominant leg"],
            summary="The dominant-leg record")
def get_dominant_leg(subject_id: int, db: SessionDep) -> DominantLegResult:
    get_or_404(db, Subject, subject_id)
    row = db.scalars(select(DominantLegResult).where(DominantLegResult.subject_id == subject_id)).first()
    if row is None:
        raise records.NotFoundError(f"no dominant-leg record for subject {subject_id} yet")
    return row
