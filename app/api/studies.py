"""Studies: a study run created from the loaded study definition, listed and read.

Why a router of its own: a study is the root every other record hangs from; creating one keeps the
definition whole in the row (app.db.records.create_study), so a later edit of the file never changes
what a run was.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import StudyIn, StudyOut
from app.auth.deps import Authorized
from app.db import records
from app.db.models import Study
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/studies", status_code=201, response_model=StudyOut, tags=["studies"],
             summary="Create a study run from the loaded study definition")
def create_study(body: StudyIn, db: SessionDep, definition: DefinitionDep, who: WhoDep) -> Study:
    return records.create_study(db, name=body.name, definition=definition, seed=body.seed, who=who)


@router.get("/studies", response_model=list[StudyOut], tags=["studies"], summary="List studies")
def list_studies(db: SessionDep) -> Sequence[Study]:
    return db.scalars(select(Study).order_by(Study.id)).all()


@router.get("/studies/{study_id}", response_model=StudyOut, tags=["studies"], summary="One study")
def get_study(study_id: int, db: SessionDep) -> Study:
    return get_or_404(db, Study, study_id)
