"""What a client sends: body limits (413 before the body is read), short 422s, parsing off the loop."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading

import msgspec
import pytest
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.testclient import TestClient
from pydantic import BaseModel

from app.api import intake
from tests.app.conftest import wait_for
from tests.signin import as_role

MIB = 1 << 20


@pytest.fixture
def client(shared_client: TestClient) -> TestClient:
    """These tests check HTTP answers and leave the station as they found it: one station per module."""
    return shared_client


def _big_array(n_bytes: int) -> bytes:
    """The measured attack of the issue: a JSON array `[1,1,…]` of about n_bytes."""
    return b"[" + b"1," * (n_bytes // 2 - 1) + b"1]"


# --- the real station -----------------------------------------------------------------------------
def test_oversize_body_is_413_with_a_message(client: TestClient) -> None:
    r = client.post("/api/events", content=_big_array(10 * MIB), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert str(1 * MIB) in r.json()["detail"]  # the default limit, 1 MiB, is named in the answer
    assert len(r.content) < 400


def test_invalid_body_under_the_limit_is_422_without_the_input(client: TestClient) -> None:
    body = _big_array(900_000)
    r = client.post("/api/events", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert len(r.content) < 2000  # 10 MB came back whole before; now only an excerpt
    err = r.json()["detail"][0]
    assert err["loc"] == ["body"]
    assert err["type"] == "model_attributes_type"  # the body of an event must be a JSON object
    assert err["input_excerpt"].startswith("'[1,1,1")  # the start of what came, no more


def test_bad_json_under_the_limit_is_422(client: TestClient) -> None:
    r = client.post("/api/events", content=b'{"type": "note", ' + b" " * 200_000,
                    headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["type"] == "json_invalid"


def test_small_invalid_body_keeps_field_and_excerpt(client: TestClient) -> None:
    r = client.post("/api/events", json={"type": "x" * 5000})
    assert r.status_code == 422
    err = r.json()["detail"][0]
    assert err["loc"] == ["body", "type"]
    assert len(err["input_excerpt"]) <= intake.EXCERPT_CHARS
    assert "x" * 5000 not in r.text


def test_mapping_model_route_allows_more_than_the_default(client: TestClient) -> None:
    # 2 MiB is over the default 1 MiB and under the model route's 8 MiB: it passes the limit and is
    # refused for what it is (no such subject), not for its size
    model = {"method": "knn_cells", "model": {"x": [[1.5] * 8] * 50_000}, "accuracy": []}
    body = json.dumps(model).encode()
    assert MIB < len(body) < 8 * MIB
    r = client.post("/api/subjects/999999/mapping-models", content=body,
                    headers={"content-type": "application/json"})
    assert r.status_code == 404
    r = client.post("/api/events", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_estop_still_works_after_refusals(client: TestClient) -> None:
    for _ in range(3):
        assert client.post("/api/events", content=_big_array(2 * MIB),
                           headers={"content-type": "application/json"}).status_code == 413
    assert client.post("/api/teleop/estop").status_code == 200
    latched = lambda: client.get("/api/teleop/state").json()["snapshot"]["safety"]["estop"]  # noqa: E731
    wait_for(latched, 30)  # on the loop's next tick
    assert client.post("/api/teleop/estop/reset").status_code == 200  # as found, for the module's next test
    wait_for(lambda: not latched(), 30)


def _deep(levels: int) -> bytes:
    """The issue's body: `[[[…]]]`, `levels` deep."""
    return b"[" * levels + b"]" * levels


def _body_routes(app: FastAPI) -> list[tuple[str, str]]:
    """(method, path) of every route whose OpenAPI entry has a request body, path parameters filled with 1."""
    return [(method.upper(), re.sub(r"\{[^}]+\}", "1", path))
            for path, item in app.openapi()["paths"].items()
            for method, op in item.items() if "requestBody" in op]


def test_a_deeply_nested_body_is_a_422_on_every_route_that_reads_one(client: TestClient) -> None:
    """1 000 levels raised RecursionError (a 500) below 64 KiB in json.loads and above it in msgspec; now
    the nesting is measured before anything parses it, on every route, at either size."""
    routes = _body_routes(client.app)
    assert len(routes) >= 30 and ("POST", "/api/studies") in routes and ("POST", "/api/events") in routes
    small, large = _deep(1000), _deep(40_000)
    assert len(small) < intake.OFFLOAD_BYTES < len(large) < MIB
    admin = as_role(client, "admin")  # the rights come before the body: an admin's routes are tried by one
    answers = {}
    for method, path in routes:
        for body in (small, large):
            for who in (client, admin):
                r = who.request(method, path, content=body, headers={"content-type": "application/json"})
                if r.status_code != 403:
                    break
            answers[(method, path, len(body))] = (r.status_code, r.text[:200])
    wrong = {k: v for k, v in answers.items() if v[0] != 422 or "too_deep" not in v[1]}
    assert not wrong, wrong
    ok = client.post("/api/events", content=b'{"type": "note", "data": {"a": ' + b"[" * 60 + b"1" + b"]" * 60 + b"}}",
                     headers={"content-type": "application/json"})
    assert ok.status_code != 422 or "too_deep" not in ok.text, "60 levels are read"


def test_an_estop_with_a_body_it_cannot_read_is_still_an_estop(client: TestClient) -> None:
    """The e-stop reads no body: whatever came with it (1 000 levels deep, not JSON at all) stops the arm."""
    latched = lambda: client.get("/api/teleop/state").json()["snapshot"]["safety"]["estop"]  # noqa: E731
    for body in (_deep(1000), _deep(40_000), b"\xff{not json"):
        r = client.post("/api/teleop/estop", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 200, r.text
        wait_for(latched, 30)
        assert client.post("/api/teleop/estop/reset").status_code == 200  # as found, for the next
        wait_for(lambda: not latched(), 30)


def test_an_anonymous_malformed_body_is_a_401_before_a_422(client: TestClient) -> None:
    """Who asks is checked before the body is read: without a sign-in, a bad body tells nothing about it."""
    anonymous = TestClient(client.app, base_url=str(client.base_url))
    for body in (_deep(1000), b"{not json", b'{"name": 1}'):
        r = anonymous.post("/api/studies", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 401, (body[:20], r.status_code, r.text[:200])


# --- the middleware itself ------------------------------------------------------------------------
@pytest.mark.parametrize(("body", "depth"), [
    (b"", 0), (b"1", 0), (b'"[[["', 0), (b"[]", 1), (b'{"a": [1, {"b": "]]]"}]}', 3),
    (rb'["\"[[", [[]]]', 3),  # an escaped quote does not end the string
    (b"[" * 1000 + b"]" * 1000, 1000), (b"{" * 70, 70),  # unclosed: still counted
])
def test_json_depth_counts_the_brackets_outside_strings(body: bytes, depth: int) -> None:
    assert intake.json_depth(body) == depth
    if depth <= 64 and body.count(b"[") == body.count(b"]") and body:
        assert _nesting(json.loads(body)) == depth  # what a parser finds


def _nesting(value) -> int:
    if isinstance(value, dict):
        return 1 + max((_nesting(v) for v in value.values()), default=0)
    if isinstance(value, list):
        return 1 + max((_nesting(v) for v in value), default=0)
    return 0


def test_body_limit_refuses_before_reading() -> None:
    """A declared length over the limit is answered without one receive() call."""
    reads: list[str] = []
    sent: list[dict] = []

    async def app(scope, receive, send) -> None:  # would read the body
        await receive()
        raise AssertionError("the app must not run")

    async def receive() -> dict:
        reads.append("read")
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        sent.append(message)

    mw = intake.BodyLimit(app, max_bytes=1000)
    scope = {"type": "http", "method": "POST", "path": "/api/events",
             "headers": [(b"content-length", b"5000")]}
    asyncio.run(mw(scope, receive, send))
    assert reads == []
    assert sent[0]["status"] == 413


def test_body_limit_counts_a_body_without_length() -> None:
    """Chunked: refused as soon as the count passes the limit, the rest never read."""
    chunks = [b"x" * 400] * 10
    reads: list[int] = []
    sent: list[dict] = []

    async def app(scope, receive, send) -> None:
        while (await receive()).get("more_body"):
            pass
        raise AssertionError("the limit must stop the read")

    async def receive() -> dict:
        reads.append(1)
        return {"type": "http.request", "body": chunks[len(reads) - 1], "more_body": len(reads) < len(chunks)}

    async def send(message: dict) -> None:
        sent.append(message)

    mw = intake.BodyLimit(app, max_bytes=1000)
    asyncio.run(mw({"type": "http", "method": "POST", "path": "/x", "headers": []}, receive, send))
    assert len(reads) == 3  # 1200 bytes > 1000 after the third chunk
    assert sent[0]["status"] == 413


class _Item(BaseModel):
    name: str
    values: list[float]


def _small_app() -> FastAPI:
    app = FastAPI()
    app.router.route_class = intake.OffloadingRoute

    @app.post("/items")
    async def items(body: _Item) -> dict:
        return {"n": len(body.values)}

    app.add_exception_handler(RequestValidationError, intake.validation_error)
    return app


@pytest.mark.parametrize("n", [5, 20_000])  # under and over OFFLOAD_BYTES
def test_offloaded_parse_gives_the_route_the_same_value(n: int) -> None:
    app = _small_app()
    with TestClient(app) as c:
        r = c.post("/items", json={"name": "a", "values": [0.5] * n})
        assert r.status_code == 200 and r.json() == {"n": n}
        bad = c.post("/items", json={"name": "a", "values": ["no"] * n})
        assert bad.status_code == 422
        assert bad.json()["detail"][0]["loc"] == ["body", "values", 0]
        assert len(bad.json()["detail"]) <= 11  # at most ten errors and a count of the rest


def spy_on_parses(monkeypatch) -> list[int]:
    """The threads that parse a body larger than OFFLOAD_BYTES, with either parser a route may use."""
    parsed_on: list[int] = []

    def spying(real):
        def parse(s, *a, **k):
            if len(s) > intake.OFFLOAD_BYTES:
                parsed_on.append(threading.get_ident())
            return real(s, *a, **k)
        return parse

    monkeypatch.setattr(json, "loads", spying(json.loads))  # FastAPI's own parse, on the loop
    monkeypatch.setattr(msgspec.json, "decode", spying(msgspec.json.decode))
    return parsed_on


def test_large_bodies_are_parsed_off_the_event_loop(monkeypatch) -> None:
    """A large body is parsed on a worker thread, never the loop's thread."""
    app = _small_app()
    with TestClient(app) as c:
        loop_thread = c.portal.call(threading.get_ident)  # the thread the app's event loop runs on
        parsed_on = spy_on_parses(monkeypatch)
        assert c.post("/items", json={"name": "a", "values": [0.5] * 20_000}).status_code == 200
    assert parsed_on and loop_thread not in parsed_on


def test_the_station_parses_large_bodies_off_its_event_loop(client: TestClient, monkeypatch) -> None:
    """Every router of the station uses the offloading route class: a large body never parses on the loop."""
    loop_thread = client.portal.call(threading.get_ident)
    parsed_on = spy_on_parses(monkeypatch)
    body = _big_array(900_000)
    for path in ("/api/events", "/api/virtual/foot", "/api/teleop/run", "/api/subjects/1/mapping-models"):
        r = client.request("PUT" if path.endswith("foot") else "POST", path, content=body,
                           headers={"content-type": "application/json"})
        assert r.status_code == 422, (path, r.status_code)
    assert len(parsed_on) == 4 and loop_thread not in parsed_on


def test_excerpt_is_short_for_any_value() -> None:
    assert intake.excerpt([1] * 10**6).startswith("list of 1000000 items")
    assert len(intake.excerpt("y" * 10**6)) <= intake.EXCERPT_CHARS
    assert len(intake.excerpt([["z" * 10**6] * 3] * 3)) <= intake.EXCERPT_CHARS  # big items, few of them
    assert intake.excerpt(3) == "3"


def test_requests_are_logged_at_debug_only(client: TestClient, caplog) -> None:
    with caplog.at_level(logging.INFO):
        client.get("/api/health")
    assert not [r for r in caplog.records if r.name in ("app.access", "uvicorn.access")]
    with caplog.at_level(logging.DEBUG, logger="app.access"):
        client.get("/api/health")
    lines = [r for r in caplog.records if r.name == "app.access"]
    assert lines and all(r.levelno == logging.DEBUG for r in lines)
    assert "GET /api/health -> 200" in lines[-1].getMessage()


def test_below_the_free_space_floor_a_trial_does_not_start_and_health_says_why(client: TestClient, monkeypatch) -> None:
    """Issue 23 item 2's floor: a disk that fills mid-trial lost 53 476 samples while health said ok. Before
    that, new trials refuse to start below STATION_MIN_FREE_MB (500 MB; an A3 subject is ~150 MB), health is
    `degraded` with the reason and the console warns below twice the floor. The disk's free space is the
    one thing faked here (`shutil.disk_usage` as the station reads it)."""
    import shutil
    from collections import namedtuple

    from app.db import session as db_session

    usage = namedtuple("usage", "total used free")
    real = shutil.disk_usage
    study = client.post("/api/studies", json={"name": "disk floor"}).json()
    subject = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "D01", "sex": "male"}).json()
    trial = {"task": "peg", "interface": "buttons", "phase": "practice"}
    for free_mb, low, below in ((800, True, False), (120, True, True)):
        monkeypatch.setattr(db_session.shutil, "disk_usage", lambda _p, f=free_mb: usage(10**12, 0, f * 2**20))
        health = client.get("/api/health").json()
        assert health["disk"]["free_mb"] == free_mb and (health["disk"]["low"], health["disk"]["below_floor"]) == (low, below)
        assert (health["status"] == "degraded") is below
    refused = client.post(f"/api/subjects/{subject['id']}/trials", json=trial)
    assert refused.status_code == 507 and "only 120 MB free" in refused.json()["detail"]
    assert "STATION_MIN_FREE_MB" in health["reasons"][0]
    monkeypatch.setattr(db_session.shutil, "disk_usage", real)
    assert client.get("/api/health").json()["status"] == "ok"
    started = client.post(f"/api/subjects/{subject['id']}/trials", json=trial)
    assert started.status_code == 201, started.text
    assert client.post(f"/api/trials/{started.json()['id']}/interrupt", json={"reason": "test"}).status_code == 200
