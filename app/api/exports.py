"""Export: every table as CSV, the codebook, each trial's and capture's samples as Parquet, one zip.

Why streamed: a study's samples do not fit in memory at once; app.db.export yields the files in
chunks and these routes only name and stream them.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from app.api.deps import EngineDep, RecordErrorRoute, SessionDep
from app.api.schemas import ExportList
from app.auth.deps import Authorized
from app.db import export, records
from app.db.models import CalibrationCapture, Trial, utcnow
from app.db.records import InvalidError, get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.get("/export", response_model=ExportList, tags=["export"], summary="The files available")
def list_exports() -> ExportList:
    return ExportList(files=[f"/api/export/{n}.csv" for n in export.EXPORT_NAMES],
                      zip="/api/export/all.zip", codebook="/api/export/codebook.csv",
                      trial_samples="/api/export/trials/{trial_id}/samples.parquet",
                      capture_samples="/api/export/captures/{capture_id}/samples.parquet")


@router.get("/export/trials/{trial_id}/samples.parquet", tags=["export"], response_class=StreamingResponse,
            summary="One trial's samples as Parquet (time order; units in the schema metadata; streamed)")
def export_trial_samples(trial_id: int, db: SessionDep, engine: EngineDep) -> StreamingResponse:
    get_or_404(db, Trial, trial_id)
    return _parquet_response(export.iter_parquet(engine, trial_id=trial_id), f"trial_{trial_id}")


@router.get("/export/captures/{capture_id}/samples.parquet", tags=["export"],
            response_class=StreamingResponse,
            summary="One calibration capture's samples as Parquet (time order; units in the schema metadata)")
def export_capture_samples(capture_id: int, db: SessionDep, engine: EngineDep) -> StreamingResponse:
    get_or_404(db, CalibrationCapture, capture_id)
    return _parquet_response(export.iter_parquet(engine, capture_id=capture_id), f"capture_{capture_id}")


def _parquet_response(chunks: Any, name: str) -> StreamingResponse:
    return StreamingResponse(chunks, media_type="application/vnd.apache.parquet",
                             headers={"Content-Disposition": f'attachment; filename="{name}.parquet"'})


SiteQuery = Annotated[str | None, Query(min_length=1, max_length=40, description="Only this site's rows "
                                          "(multi-site); default every site's, each row with its site")]


@router.get("/export/all.zip", tags=["export"], response_class=StreamingResponse,
            summary="Every table's CSV, codebook.csv and each trial's and capture's samples as Parquet in one "
                    "zip (streamed)")
def export_zip(engine: EngineDep, site: SiteQuery = None) -> StreamingResponse:
    stamp = utcnow().strftime("%Y%m%dT%H%M%SZ")
    return StreamingResponse(export.iter_zip(engine, site=site), media_type="application/zip",
                             headers={"Content-Disposition": f'attachment; filename="station-{stamp}.zip"'})


@router.get("/export/codebook.csv", tags=["export"], response_class=StreamingResponse,
            summary="file, column, unit, meaning of every exported column")
def export_codebook() -> StreamingResponse:
    return _csv_response(export.iter_codebook(), "codebook")


@router.get("/export/{name}.csv", tags=["export"], response_class=StreamingResponse,
            summary="One table as CSV (UTF-8, streamed)")
def export_table(name: str, engine: EngineDep, site: SiteQuery = None) -> StreamingResponse:
    if name not in export.EXPORT_NAMES:
        raise records.NotFoundError(f"no export named {name!r}; known: {', '.join(export.EXPORT_NAMES)}")
    if site is not None and not export.has_site(name):
        raise InvalidError(f"{name}.csv is shared by every site; export it without ?site=")
    return _csv_response(export.iter_csv(engine, name, site=site), name)


def _csv_response(chunks: Any, name: str) -> StreamingResponse:
    return StreamingResponse((c.encode("utf-8") for c in chunks), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})
