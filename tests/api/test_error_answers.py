"""Errors become HTTP answers in one place: the app's handlers (app.api.deps.install_error_handlers).

A route only raises what went wrong (a record not found, a conflict, a refusal of the control loop); the
status and the ``{"detail": message}`` body come from the one table of handlers, whatever router or
route class the route has. Before, each router converted its own (a route class, raw HTTPExceptions,
a helper), and an error raised where none of them caught it was a 500.
"""

from __future__ import annotations

import pytest
from fastapi import APIRouter, FastAPI
from fastapi.testclient import TestClient

from app.api.deps import BadInputError, install_error_handlers
from app.db.records import ConflictError, InvalidError, NotFoundError
from app.study import QuestionnaireError
from app.teleop import TeleopError

RAISED = {
    "missing": (NotFoundError("trial 7 not found"), 404, "trial 7 not found"),
    "conflict": (ConflictError("capture 3 is still running; finish it first"), 409,
                 "capture 3 is still running; finish it first"),
    "invalid": (InvalidError("repetition 4 of 'F': the study asks for 3"), 422,
                "repetition 4 of 'F': the study asks for 3"),
    "bad-input": (BadInputError("body.t_ns", "NaN cannot be stored"), 422, "body.t_ns: NaN cannot be stored"),
    "loop": (TeleopError("a run is in progress"), 409, "a run is in progress"),
}


def _app() -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)
    plain = APIRouter()  # the default route class: no conversion of its own

    @plain.get("/raise/{name}")
    def raising(name: str) -> dict:
        raise RAISED[name][0]

    @plain.get("/questionnaire")
    def questionnaire() -> dict:
        raise QuestionnaireError([("q1", "out of range"), ("q4", "missing")])

    app.include_router(plain)
    return app


@pytest.mark.parametrize("name", sorted(RAISED))
def test_an_error_raised_by_any_route_is_answered_with_its_status_and_message(name: str) -> None:
    _, status, message = RAISED[name]
    with TestClient(_app()) as client:
        r = client.get(f"/raise/{name}")
    assert r.status_code == status
    assert r.json() == {"detail": message}


def test_questionnaire_problems_come_back_item_by_item() -> None:
    with TestClient(_app()) as client:
        r = client.get("/questionnaire")
    assert r.status_code == 422
    assert r.json()["detail"] == "invalid questionnaire answers: q1: out of range; q4: missing"
    assert r.json()["problems"] == [{"item": "q1", "message": "out of range"},
                                    {"item": "q4", "message": "missing"}]
