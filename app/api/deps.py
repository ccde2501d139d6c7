"""Named dependencies of the API routes, and the route class that turns record errors into 4xx.

Why here: routes stay a few lines (``SessionDep``, ``DefinitionDep``...), and the one mapping from the
records layer's errors to HTTP lives in one place: NotFoundError -> 404, ConflictError -> 409,
InvalidError / QuestionnaireError / StudyDefinitionError -> 422, each with a message naming the problem.
The lead's ``create_app`` sets ``app.state.sessionmaker``, ``app.state.recorder`` and
``app.state.study_definition``; nothing else is read from the app.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Callable, Coroutine, Iterator
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, model_validator
from sqlalchemy import Engine
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from app.api.intake import OFFLOAD_BYTES, OffloadingRoute, is_json, too_deep, validation_error
from app.auth.deps import actor_name, authorize
from app.auth.rights import BODY_ACTIONS
from app.capture import CaptureRecorder
from app.db.recorder import Recorder
from app.db.records import ConflictError, InvalidError, NotFoundError
from app.db.session import disk_space, is_disk_full
from app.settings import Settings
from app.study import QuestionnaireError, StudyDefinition
from app.teleop import TeleopError

logger = logging.getLogger(__name__)


# The widest integer a column holds: ids, counts, days and seeds are INTEGER, 32-bit on PostgreSQL.
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
# Integers inside free JSON (payloads, models) are kept as JSON text, but no reader takes more than 64 bits.
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
_INTEGER = re.compile(r"[+-]?\d+")


class BadInputError(Exception):
    """A request the records must not store: a value the JSON allows but no column or reader can keep."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(f"{where}: {message}")
        self.where, self.message = where, message


def _reject_constant(name: str) -> Any:
    raise BadInputError("body", f"{name} is not a number the records can store; send a finite number")


def check_text(value: str, where: str) -> None:
    """NUL (PostgreSQL refuses it) and lone surrogates (not encodable as UTF-8) are refused."""
    if "\x00" in value:
        raise BadInputError(where, "text contains a NUL character")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise BadInputError(where, "text contains a lone surrogate (not valid Unicode)") from None


def check_json_value(value: Any, *, where: str = "body") -> None:
    """Walk a parsed JSON body: finite numbers, 64-bit integers, storable text, wherever they appear."""
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int):
        if not INT64_MIN <= value <= INT64_MAX:
            raise BadInputError(where, f"integer {value} is outside the 64-bit range")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise BadInputError(where, f"{value!r} is not a finite number")
    elif isinstance(value, str):
        check_text(value, where)
    elif isinstance(value, dict):
        for key, item in value.items():
            check_text(key, f"{where}.{key!r}")
            check_json_value(item, where=f"{where}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            check_json_value(item, where=f"{where}[{i}]")


def check_request_values(path_params: dict[str, Any], query: list[tuple[str, str]]) -> None:
    """Integer-looking path and query values fit a 32-bit column; every value is storable text."""
    for kind, items in (("path", list(path_params.items())), ("query", query)):
        for name, raw in items:
            where = f"{kind} parameter {name!r}"
            text = str(raw)
            check_text(text, where)
            if _INTEGER.fullmatch(text.strip()) and not INT32_MIN <= int(text) <= INT32_MAX:
                raise BadInputError(where, f"{text} is outside the range of the records' integers "
                                           f"({INT32_MIN}..{INT32_MAX})")


async def check_request(request: Request) -> None:
    """Refuse what no column can keep before any handler sees it (422 via BadInputError)."""
    check_request_values(request.path_params, request.query_params.multi_items())
    if request.method in ("POST", "PUT", "PATCH"):
        body = await request.body()  # Starlette caches it: the handler reads the same bytes
        # a large body is parsed and checked in OffloadingRoute's worker thread, never on the event loop
        if body and len(body) < OFFLOAD_BYTES and is_json(request.headers.get("content-type")):
            try:
                parsed = json.loads(body, parse_constant=_reject_constant)
            except (ValueError, UnicodeDecodeError):
                return  # not JSON at all: the handler's own parsing says so
            check_json_value(parsed)


class StrictIn(BaseModel):
    """Base of every request body: unknown keys are refused (a misspelt field is never dropped silently),
    NaN and Infinity are refused, and every top-level integer fits the 32-bit columns."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _integers_fit(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, value in data.items():
                if isinstance(value, int) and not isinstance(value, bool) and not INT32_MIN <= value <= INT32_MAX:
                    raise ValueError(f"{name}: {value} is outside {INT32_MIN}..{INT32_MAX}")
        return data


def _answer(status_code: int, message_of: Callable[[Any], str]) -> Callable[[Request, Exception], Response]:
    def handler(request: Request, exc: Exception) -> Response:
        return JSONResponse({"detail": message_of(exc)}, status_code=status_code)

    return handler


def _integrity_conflict(request: Request, exc: Exception) -> Response:
    # A race the checks above the database could not see (two starts at once): the database's constraint
    # decided; say which one.
    orig = getattr(exc, "orig", exc)
    logger.warning("integrity conflict on %s: %s", request.url.path, orig)
    return JSONResponse({"detail": f"conflicts with a stored record: {orig}"}, status_code=409)


def _questionnaire_problems(request: Request, exc: Exception) -> Response:
    problems = [{"item": item, "message": message} for item, message in getattr(exc, "problems", ())]
    return JSONResponse({"detail": str(exc), "problems": problems}, status_code=422)


BUSY_RETRY_S = 5  # Retry-After of a 503 for a database another program holds locked


def _database_unavailable(request: Request, exc: Exception) -> Response:
    """The database could not take the request: locked by another program (503, try again), its disk
    full (507), or not reachable (503). Nothing of the request was written: its transaction rolled back."""
    text = str(getattr(exc, "orig", exc)).lower()
    if "locked" in text or "busy" in text or "lock timeout" in text or "could not obtain lock" in text:
        return JSONResponse({"detail": "the database is busy: another program holds a lock on it (a SQLite "
                             "browser with a change open?); nothing was written, try again. Read it while the "
                             "station runs with `python -m app db snapshot OUT` (docs/RECORDS.md)"},
                            status_code=503, headers={"Retry-After": str(BUSY_RETRY_S)})
    if is_disk_full(exc):
        return JSONResponse({"detail": "the disk of the database is full: nothing was written"}, status_code=507)
    logger.warning("database unavailable for %s %s: %s", request.method, request.url.path, text[:300])
    return JSONResponse({"detail": f"the database cannot be written or read now ({text[:160]}); nothing was "
                         "written"}, status_code=503, headers={"Retry-After": str(BUSY_RETRY_S)})


ERROR_ANSWERS: tuple[tuple[type[Exception], Callable[[Request, Exception], Response]], ...] = (
    (BadInputError, _answer(422, lambda exc: f"{exc.where}: {exc.message}")),
    (NotFoundError, _answer(404, lambda exc: exc.message)),
    (ConflictError, _answer(409, lambda exc: exc.message)),
    (InvalidError, _answer(422, lambda exc: exc.message)),
    (IntegrityError, _integrity_conflict),
    (OperationalError, _database_unavailable),
    (QuestionnaireError, _questionnaire_problems),
    (TeleopError, _answer(409, str)),  # the loop refused (a run while another runs, an e-stop held)
)
"""Every error a route lets through, and its HTTP answer: the one place errors become 4xx."""


def install_error_handlers(app: FastAPI) -> None:
    """The app-wide error answers (create_app and the tests' apps call this): the 422 of a bad request names
    the field and quotes a short excerpt of the value, never the value (a NaN or a lone surrogate cannot
    break it); the records' and the loop's refusals are answered by :data:`ERROR_ANSWERS`."""
    app.add_exception_handler(RequestValidationError, validation_error)
    for kind, handler in ERROR_ANSWERS:
        app.add_exception_handler(kind, handler)


class RecordErrorRoute(OffloadingRoute):
    """An APIRoute that refuses values no column can keep (:func:`check_request`) before the handler runs,
    and parses large bodies off the event loop (:class:`OffloadingRoute`, which runs the same value check
    in its worker thread). What it raises is answered by the app's handlers (:func:`install_error_handlers`)."""

    value_check = staticmethod(check_json_value)

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        reads_body = self.body_field is not None or any((m, self.path) in BODY_ACTIONS for m in self.methods or ())

        async def route_handler(request: Request) -> Response:
            # who asks comes first: an anonymous request is a 401 whatever its body (the router's own
            # dependency asks again and gets the same answer, cached)
            await authorize(request)
            if not reads_body:  # the route reads no body (the e-stop): whatever was sent is not looked at
                check_request_values(request.path_params, request.query_params.multi_items())
                return await handler(request)
            if request.method in ("POST", "PUT", "PATCH") and is_json(request.headers.get("content-type")):
                body = await request.body()
                if len(body) < OFFLOAD_BYTES and (refusal := too_deep(body)) is not None:
                    return refusal  # (a larger body is measured in the parsing thread)
            await check_request(request)
            return await handler(request)

        return route_handler


def require_free_space(request: Request) -> None:
    """A new trial needs room to record: below the floor, its start is a 507 that says how much is left."""
    settings: Settings | None = getattr(request.app.state, "settings", None)
    if settings is None:
        return
    disk = disk_space(settings.data_dir, settings.min_free_mb)
    if disk["below_floor"]:
        raise HTTPException(507, f"only {disk['free_mb']} MB free on {disk['path']}: a new trial needs at least "
                                 f"{disk['floor_mb']} MB (STATION_MIN_FREE_MB); free some space (an export "
                                 "copied elsewhere, old exports or logs) and try again")


FreeSpace = Depends(require_free_space)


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


def get_who(request: Request) -> str:
    """Who makes the change, for the audit log: the signed-in account (app.auth; ``X-Station-User`` is no
    longer trusted)."""
    return actor_name(request)


SessionDep = Annotated[Session, Depends(get_db)]
EngineDep = Annotated[Engine, Depends(get_engine)]
DefinitionDep = Annotated[StudyDefinition, Depends(get_definition)]
RecorderDep = Annotated[Recorder | None, Depends(get_recorder)]
WhoDep = Annotated[str, Depends(get_who)]


def capture_recorder(request: Request, interface: str) -> CaptureRecorder | None:
    """The station's recorder of captures on `interface` (None without a station, a link or a database)."""
    station = getattr(request.app.state, "station", None)
    return getattr(station, "captures" if interface == "pedal" else "button_captures", None)
