"""`create_app(settings)`: the FastAPI application whose lifespan starts and stops the station."""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from sqlalchemy.orm import Session, sessionmaker
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import pages
from app.api import accounts as account_routes
from app.api import intake
from app.api import observer as observer_routes
from app.api import runs as run_routes
from app.api import station as station_routes
from app.api import study as study_routes
from app.api import teleop as teleop_routes
from app.api.deps import install_error_handlers
from app.api.docs import add_offline_docs
from app.auth import accounts, install
from app.db.migrate import mark_interrupted_trials, upgrade_to_head
from app.db.recorder import Recorder
from app.db.session import make_engine, make_sessionmaker
from app.settings import Settings
from app.station import Station
from app.study import load_study

log = logging.getLogger(__name__)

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
        factory = make_sessionmaker(engine)
        # a trial left running by a crash or a kill is kept, marked interrupted with the reason
        mark_interrupted_trials(factory, "the station stopped while it was running (crash or restart)")
        _first_start_link(factory, settings)
        recorder = Recorder(factory)
        station: Station | None = None
        try:
            recorder.start()
            app.state.sessionmaker = factory
            app.state.recorder = recorder
            app.state.study_definition = definition
            station = Station(settings, recorder=recorder, sessionmaker=factory)
            app.state.station = station
            station.start()
            yield
        finally:
            try:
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
    app.add_exception_handler(StarletteHTTPException, pages.html_errors)
    app.include_router(pages.router)
    app.include_router(account_routes.router)
    app.include_router(observer_routes.router)
    app.include_router(station_routes.router)
    app.include_router(teleop_routes.router)
    app.include_router(teleop_routes.ws_router)
    app.include_router(run_routes.router)
    app.include_router(study_routes.router)
    add_offline_docs(app)
    app.mount("/static", pages.static_files(), name="static")  # after /static/swagger-ui: it must match first
    # the last added is the outermost: a body over the limit is refused before anything reads it
    app.add_middleware(intake.AccessLog)
    app.add_middleware(intake.BodyLimit, max_bytes=settings.max_body_bytes,
                       larger={MODEL_ROUTE: settings.max_model_body_bytes})

    return app


def _first_start_link(factory: sessionmaker[Session], settings: Settings) -> None:
    """No account yet: write a one-time link for creating the admin to the log (as Jupyter does)."""
    with factory() as db:
        token = accounts.new_first_link(db)
        db.commit()
    if token is not None:
        host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
        log.warning("no accounts yet: open http://%s:%s/auth/first?token=%s to create the admin account "
                    "(one use, 24 h)", host, settings.port, token)
