"""Mapping models (Ch. 4): a fitted model and its accuracy table stored, listed, read, activated.

Why apart from the fit (app/api/runs.py): a model fitted elsewhere is stored here as JSON; both go
through app.db.records.store_mapping_model, the one place a model row is built.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import MappingModelFull, MappingModelIn, MappingModelOut
from app.auth.deps import Authorized
from app.db import records
from app.db.models import MappingModel, Subject
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/mapping-models", status_code=201, response_model=MappingModelFull,
             tags=["calibration"], summary="Store a fitted mapping model and its accuracy table")
def create_mapping_model(subject_id: int, body: MappingModelIn, db: SessionDep, who: WhoDep) -> MappingModel:
    return records.store_mapping_model(db, subject_id=subject_id, method=body.method, model=body.model,
                                       accuracy=[r.model_dump() for r in body.accuracy], active=body.active,
                                       who=who)


@router.get("/subjects/{subject_id}/mapping-models", response_model=list[MappingModelOut], tags=["calibration"],
            summary="The subject's mapping models (metadata and accuracy tables)")
def list_mapping_models(subject_id: int, db: SessionDep) -> Sequence[MappingModel]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(MappingModel).where(MappingModel.subject_id == subject_id)
                      .order_by(MappingModel.id)).all()


@router.get("/mapping-models/{model_id}", response_model=MappingModelFull, tags=["calibration"],
            summary="One mapping model including its JSON")
def get_mapping_model(model_id: int, db: SessionDep) -> MappingModel:
    return get_or_404(db, MappingModel, model_id)


@router.post("/mapping-models/{model_id}/activate", response_model=MappingModelOut, tags=["calibration"],
             summary="Make this model the subject's mapping in use")
def activate_mapping_model(model_id: int, db: SessionDep, who: WhoDep) -> MappingModel:
    return records.use_mapping_model(db, get_or_404(db, MappingModel, model_id), who=who)
