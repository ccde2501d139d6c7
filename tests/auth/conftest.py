"""A station without devices (sign-in and rights need none), shared by the module's tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.routing import APIWebSocketRoute
from fastapi.testclient import TestClient
from starlette.routing import Mount, WebSocketRoute

from app.main import create_app
from app.settings import Settings
from tests.quiet import without_devices
from tests.signin import BASE_URL


def all_routes(app) -> set[tuple[str, str]]:
    """Every (method, path) the app answers, websockets as WS, mounts as GET of their prefix."""
    found: set[tuple[str, str]] = set()

    def walk(routes) -> None:
        for route in routes:
            original = getattr(route, "original_router", None)
            if original is not None:  # FastAPI's included router
                walk(original.routes)
            elif isinstance(route, Mount):
                found.add(("GET", route.path))
            elif isinstance(route, APIWebSocketRoute | WebSocketRoute):
                found.add(("WS", route.path))
            else:
                found.update((m, route.path) for m in (route.methods or ()) if m != "HEAD")

    walk(app.router.routes)
    return found


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("auth") / "data", viser_port=0, **without_devices(),
                        _env_file=None)
    with TestClient(create_app(settings), base_url=BASE_URL) as client:
        yield client
