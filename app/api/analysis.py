"""The study report on the station: its status, regenerate it (off the event loop), read the HTML and CSV.

Why its own router: the analysis (app/analysis) reads an export zip; this router only starts that in a
worker thread (app.analysis.jobs) and serves the files it wrote. "The current study" is the newest one
unless ``study_id`` names another.
"""

from __future__ import annotations

import logging
import threading
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import FileResponse
from sqlalchemy import func, select

from app.analysis.jobs import ReportJobs, ReportStatus
from app.api.deps import EngineDep, RecordErrorRoute, SessionDep, WhoDep
from app.auth.deps import Authorized
from app.db.models import Study

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/analysis", tags=["analysis"], route_class=RecordErrorRoute, dependencies=[Authorized])
_jobs_lock = threading.Lock()


class ReportStatusOut(ReportStatus):
    study_id: int | None  # type: ignore[assignment]  # None only before the first study exists (state "none")
    study_name: str | None
    html: str | None = None
    numbers_csv: str | None = None


def get_jobs(request: Request, engine: EngineDep) -> ReportJobs:
    with _jobs_lock:
        jobs = getattr(request.app.state, "report_jobs", None)
        if jobs is None:
            jobs = ReportJobs(request.app.state.settings.data_dir / "reports", engine)
            request.app.state.report_jobs = jobs
    return jobs


JobsDep = Annotated[ReportJobs, Depends(get_jobs)]
StudyQuery = Annotated[int | None, Query(ge=1, description="study id (default: the newest study)")]


def _study(db: SessionDep, study_id: int | None) -> Study:
    if study_id is None:
        study_id = db.scalar(select(func.max(Study.id)))
        if study_id is None:
            raise HTTPException(404, "there is no study yet: the report is of a study's records")
    study = db.get(Study, study_id)
    if study is None:
        raise HTTPException(404, f"study id {study_id} not found")
    return study


def _out(jobs: ReportJobs, study: Study) -> ReportStatusOut:
    status = jobs.status(study.id)
    made = (jobs.folder(study.id) / "report.html").is_file()
    return ReportStatusOut(**status.model_dump(), study_name=study.name,
                           html=f"/api/analysis/report.html?study_id={study.id}" if made else None,
                           numbers_csv=f"/api/analysis/numbers.csv?study_id={study.id}" if made else None)


@router.get("/report", response_model=ReportStatusOut, summary="The current study's report: its state and files")
def report_status(db: SessionDep, jobs: JobsDep, study_id: StudyQuery = None) -> ReportStatusOut:
    if study_id is None and db.scalar(select(func.max(Study.id))) is None:
        # not an error: a new station has no study yet (the admin page asks on its first load)
        return ReportStatusOut(study_id=None, study_name=None, state="none")
    return _out(jobs, _study(db, study_id))


@router.post("/report", response_model=ReportStatusOut, status_code=202,
             summary="Regenerate the report from a fresh export (in the background; poll GET)")
def regenerate_report(db: SessionDep, jobs: JobsDep, who: WhoDep, study_id: StudyQuery = None) -> ReportStatusOut:
    study = _study(db, study_id)
    _status, started = jobs.start(study.id, who=who)
    if started:
        log.info("%s asked for the report of study %d", who, study.id)
    return _out(jobs, study)


def _file(db: SessionDep, jobs: JobsDep, study_id: int | None, name: str, media_type: str) -> FileResponse:
    study = _study(db, study_id)
    path = jobs.folder(study.id) / name
    if not path.is_file():
        raise HTTPException(404, f"study {study.id} has no report yet: POST /api/analysis/report makes one")
    return FileResponse(path, media_type=media_type)


@router.get("/report.html", summary="The report as one self-contained HTML page")
def report_html(db: SessionDep, jobs: JobsDep, study_id: StudyQuery = None) -> FileResponse:
    return _file(db, jobs, study_id, "report.html", "text/html; charset=utf-8")


@router.get("/numbers.csv", summary="Every number the report shows, as CSV")
def report_numbers(db: SessionDep, jobs: JobsDep, study_id: StudyQuery = None) -> FileResponse:
    return _file(db, jobs, study_id, "numbers.csv", "text/csv; charset=utf-8")
