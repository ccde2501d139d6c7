"""`create_app(settings)`: the FastAPI application whose lifespan starts and stops the station."""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from sqlalchemy import make_url
from sqlalchemy.orm import Session, sessionmaker
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import pages
from app.api import accounts as account_routes
from app.api import analysis as analysis_routes
from app.api import (
    audit,
    breaks,
    captures,
    dominant_leg,
    events,
    exports,
    intake,
    mapping_models,
    questionnaires,
    sessions,
    studies,
    subjects,
    trials,
)
from app.api import observer as observer_routes
from app.api import replay as replay_routes
from app.api import runs as run_routes
from app.api import screen as screen_routes
from app.api import station as station_routes
from app.api import teleop as teleop_routes
from app.api import view as view_routes
from app.api.deps import install_error_handlers
from app.api.docs import add_offline_docs
from app.auth import accounts, install
from app.db.migrate import mark_interrupted_trials, upgrade_to_head
from app.db.recorder import Recorder
from app.db.session import disk_space, make_engine, make_sessionmaker
from app.db.sites import check_site
from app.db.spool import Spool
from app.lsl import start_lsl
from app.settings import Settings
from app.station import Station
from app.study import load_study

log = logging.getLogger(__name__)

# The study's records, one router per resource, in the order the OpenAPI schema lists them.
STUDY_ROUTERS = (studies, subjects, sessions, dominant_leg, captures, mapping_models, trials, breaks, events,
                 questionnaires, audit, exports)
MODEL_ROUTE = r"/api/subjects/[0-9]+/mapping-models"  # the one route whose bodies are big by nature


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; nothing starts until the lifespan runs (uvicorn or `TestClient` as a context)."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # the link readers and the web server share the GIL with the control thread: switch often enough
        # that a 1 kHz tick is not kept waiting for the default 5 ms (the process is set up here, not by
        # the station it starts)
        sys.setswitchinterval(0.001)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        definition = load_study(settings.study_path)
        upgrade_to_head(settings.db_url)
        engine = make_engine(settings.db_url)
        factory = make_sessionmaker(engine, site=settings.site)
        check_site(factory)  # a shared database needs every station to name its site
        # a trial left running by a crash or a kill is kept, marked interrupted with the reason
        mark_interrupted_trials(factory, "the station stopped while it was running (crash or restart)")
        _first_start_link(factory, settings)
        # a shared (PostgreSQL) database can be lost mid-trial, any database's disk can fill: samples then
        # go to a local spool (or memory, when the spool's disk is the full one)
        recorder = Recorder(factory, spool=Spool(settings.spool_path), on_lost=lambda: _database_lost(app))
        station: Station | None = None
        lsl = None
        try:
            recorder.start()
            app.state.sessionmaker = factory
            app.state.recorder = recorder
            app.state.study_definition = definition
            station = Station(settings, recorder=recorder, sessionmaker=factory)
            app.state.station = station
            station.start()
            lsl = start_lsl(settings, station, factory) if settings.lsl else None
            yield
        finally:
            try:
                if lsl is not None:
                    lsl.stop()
                if getattr(app.state, "replay", None) is not None:
                    app.state.replay.close()  # the replay's view process, made on the first replay
                if station is not None:
                    station.stop()
            finally:
                recorder.stop()
                engine.dispose()

    app = FastAPI(
        title="Foot-interface study station",
        description="Runs the Appendix A3 study: pedal and button box links, mappings, the simulated "
        "IRB120, the peg and wire tasks, and the study records.",
        version="0.1.0",
        lifespan=lifespan,
        docs_url=None,  # served by add_offline_docs, from local assets
        redoc_url=None,
    )
    app.state.settings = settings
    install_error_handlers(app)
    install(app, settings)
    # Starlette types a handler as taking any Exception; it calls this one only with its HTTPException
    app.add_exception_handler(StarletteHTTPException, pages.html_errors)  # type: ignore[arg-type]  # see above
    app.include_router(pages.router)
    app.include_router(account_routes.router)
    app.include_router(observer_routes.router)
    app.include_router(station_routes.router)
    app.include_router(teleop_routes.router)
    app.include_router(teleop_routes.ws_router)
    app.include_router(run_routes.router)
    app.include_router(replay_routes.router)
    for records_routes in STUDY_ROUTERS:  # in the order the OpenAPI schema lists them
        app.include_router(records_routes.router)
    app.include_router(analysis_routes.router)
    app.include_router(view_routes.router)
    app.include_router(screen_routes.router)
    add_offline_docs(app)
    app.mount("/static", pages.static_files(), name="static")  # after /static/swagger-ui: it must match first
    # the last added is the outermost: a body over the limit is refused before anything reads it
    app.add_middleware(intake.AccessLog)
    app.add_middleware(intake.BodyLimit, max_bytes=settings.max_body_bytes,
                       larger={MODEL_ROUTE: settings.max_model_body_bytes})

    return app


DATABASE_LOST = ("the station lost its database connection mid-trial; the samples it could not write were "
                 "kept in its spool and written when the database was back")


DISK_FULL = ("disk full: {free_mb} MB free on {path}; the station stopped the trial. The samples it could not "
             "write were kept (spool or memory) and written once there was room; any it could not keep are "
             "counted in the trial's samples_lost event")


def database_loss_reason(app: FastAPI) -> str:
    """Why the recorder takes no writes, in the words a trial's interrupted_reason and health use."""
    recorder = app.state.recorder
    if recorder.stats().loss != "disk full":
        return DATABASE_LOST
    settings: Settings = app.state.settings
    url = make_url(settings.db_url)
    folder = Path(url.database).parent if url.get_backend_name() == "sqlite" and url.database else settings.data_dir
    disk = disk_space(folder, settings.min_free_mb)
    return DISK_FULL.format(free_mb=disk["free_mb"], path=disk["path"])


def _database_lost(app: FastAPI) -> None:
    """The recorder cannot write (no database, or a full disk): stop the run (the arm with it). Its result,
    which interrupts the trial, waits in the recorder with the samples until the database takes writes."""
    station = getattr(app.state, "station", None)
    teleop = getattr(station, "teleop", None)
    if teleop is None or not (teleop.snapshot() or {}).get("run"):
        return
    reason = database_loss_reason(app)
    log.error("the database takes no writes: stopping the run (%s)", reason)
    try:
        teleop.stop_run(reason, by="station")
    except Exception:  # noqa: BLE001 - the loop may be stopping; the arm's own safety holds it then
        log.exception("could not stop the run after the database was lost")


def _first_start_link(factory: sessionmaker[Session], settings: Settings) -> None:
    """No account yet: write a one-time link for creating the admin to the log (as Jupyter does)."""
    with factory() as db:
        token = accounts.new_first_link(db)
        db.commit()
    if token is not None:
        host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
        log.warning("no accounts yet: open http://%s:%s/auth/first?token=%s to create the admin account "
                    "(one use, 24 h)", host, settings.port, token)
