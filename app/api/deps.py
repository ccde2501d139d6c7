"""Named dependencies of the API routes, and the route class that turns record errors into 4xx.

Why here: routes stay a few lines (``SessionDep``, ``DefinitionDep``...), and the one mapping from the
records layer's errors to HTTP lives in one place: NotFoundError -> 404, ConflictError -> 409,
InvalidError / QuestionnaireError / StudyDefinitionError -> 422, each with a message naming the problem.
The lead's ``create_app`` sets ``app.state.sessionmaker``, ``app.state.recorder`` and
``app.state.study_definition``; nothing else is read from the app.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Coroutine, Iterator
from typing import Annotated, Any

from fastapi import Depends, Header, HTTPException, Request, Response
from fastapi.responses import JSONResponse
from sqlalchemy import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.api.intake import OffloadingRoute
from app.db.recorder import Recorder
from app.db.records import ConflictError, InvalidError, NotFoundError
from app.study import QuestionnaireError, StudyDefinition

logger = logging.getLogger(__name__)


class RecordErrorRoute(OffloadingRoute):
    """An APIRoute whose handler answers record errors with 4xx JSON ``{"detail": message}`` (and parses
    large bodies off the event loop, as every route does)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            try:
                return await handler(request)
            except NotFoundError as exc:
                return JSONResponse({"detail": exc.message}, status_code=404)
            except ConflictError as exc:
                return JSONResponse({"detail": exc.message}, status_code=409)
            except InvalidError as exc:
                return JSONResponse({"detail": exc.message}, status_code=422)
            except IntegrityError as exc:
                # A race the checks above the database could not see (two starts at once): the database's
                # constraint decided; say which one.
                logger.warning("integrity conflict on %s: %s", request.url.path, exc.orig)
                return JSONResponse({"detail": f"conflicts with a stored record: {exc.orig}"}, status_code=409)
            except QuestionnaireError as exc:
                problems = [{"item": item, "message": message} for item, message in exc.problems]
                return JSONResponse({"detail": str(exc), "problems": problems}, status_code=422)

        return route_handler


def get_db(request: Request) -> Iterator[Session]:
    factory = getattr(request.app.state, "sessionmaker", None)
    if factory is None:
        raise HTTPException(503, "the database is not configured (app.state.sessionmaker is unset)")
    with factory() as session:
        yield session


def get_engine(request: Request) -> Engine:
    factory = getattr(request.app.state, "sessionmaker", None)
    if factory is None:
        raise HTTPException(503, "the database is not configured (app.state.sessionmaker is unset)")
    return factory.kw["bind"]


def get_definition(request: Request) -> StudyDefinition:
    definition = getattr(request.app.state, "study_definition", None)
    if definition is None:
        raise HTTPException(503, "no study definition is loaded (app.state.study_definition is unset)")
    return definition


def get_recorder(request: Request) -> Recorder | None:
    return getattr(request.app.state, "recorder", None)


def get_who(x_station_user: Annotated[str | None, Header(max_length=60)] = None) -> str:
    """Who makes the change, for the audit log (header ``X-Station-User``; default ``experimenter``)."""
    return (x_station_user or "experimenter").strip() or "experimenter"


SessionDep = Annotated[Session, Depends(get_db)]
EngineDep = Annotated[Engine, Depends(get_engine)]
DefinitionDep = Annotated[StudyDefinition, Depends(get_definition)]
RecorderDep = Annotated[Recorder | None, Depends(get_recorder)]
WhoDep = Annotated[str, Depends(get_who)]


def stop_run_of_trial(request: Request, trial_id: int, reason: str) -> None:
    """When the study API ends a trial that the loop is running, the run stops with it; the route's own
    outcome is the record (the run is detached from the trial first, so it writes no result of its own)."""
    station = getattr(request.app.state, "station", None)
    teleop = getattr(station, "teleop", None)
    if teleop is None:
        return
    try:
        teleop.stop_run(reason, trial_id=trial_id, detach=True)  # a no-op unless it is this trial's run
    except Exception as exc:  # the loop refused or is gone: the record is ended all the same
        logger.warning("could not stop the run of trial %s: %s", trial_id, exc)
