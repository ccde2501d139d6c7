"""`create_app(settings)`: the FastAPI application whose lifespan starts and stops the station."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import RedirectResponse

from app.api import station as station_routes
from app.settings import Settings
from app.station import Station

log = logging.getLogger(__name__)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; nothing starts until the lifespan runs (uvicorn or `TestClient` as a context)."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        station = Station(settings)
        app.state.station = station
        station.start()
        try:
            yield
        finally:
            station.stop()

    app = FastAPI(
        title="Foot-interface study station",
        description="Runs the Appendix A3 study: pedal and button box links, mappings, the simulated "
        "IRB120, the peg and wire tasks, and the study records.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.include_router(station_routes.router)

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/docs")

    return app
