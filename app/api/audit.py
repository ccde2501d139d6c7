"""The audit trail, oldest first: every create and correction, with who, when and why.

Why read-only: the trail is written only by the records functions that change a row.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Annotated, Any

from fastapi import APIRouter, Query

from app.api.deps import RecordErrorRoute, SessionDep
from app.api.schemas import AuditOut
from app.auth.deps import Authorized
from app.db import records

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.get("/audit", response_model=list[AuditOut], tags=["audit"], summary="The audit trail, oldest first")
def list_audit(
    db: SessionDep,
    table: str | None = None,
    row_id: int | None = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Sequence[Any]:
    return records.audit_entries(db, table_name=table, row_id=row_id, limit=limit, offset=offset)
