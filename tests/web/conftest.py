"""Browser tests: a real station served by uvicorn on a free port, driven by Debian's Chromium (Playwright).

Nothing is mocked between the browser and the station: the pages, the API, the websockets, the control loop
and the virtual devices are the ones `make run` starts. Screenshots go to reports/screenshots/ (git-ignored).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi import FastAPI

from app.auth import accounts
from app.main import create_app
from app.settings import Settings
from tests.app.conftest import free_port

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "reports" / "screenshots"
PASSWORD = "pass-word-1"
ROLES = ("experimenter", "observer", "admin")


@dataclass
class LiveStation:
    app: FastAPI
    base: str
    viser_port: int
    tokens: dict[str, str] = field(default_factory=dict)

    def origins(self) -> tuple[str, ...]:
        return (self.base,)  # the 3D view too: pages reach viser only through the station's /view/

    def headers(self, role: str = "experimenter") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[role]}"}

    def client(self, role: str = "experimenter") -> httpx.Client:
        """An API client signed in as `role` (for tests/hold.py's helpers, as a script would be)."""
        return httpx.Client(base_url=self.base, headers=self.headers(role), timeout=30)


def serve(settings: Settings) -> Iterator[LiveStation]:
    """The station under uvicorn in a thread of this process (the tests reach its devices for the virtual
    operator); accounts ana (experimenter), obi (observer), ada (admin), each with a token as well."""
    port = free_port()
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the station did not start")
        time.sleep(0.05)
    live = LiveStation(app=app, base=f"http://127.0.0.1:{port}", viser_port=settings.viser_port)
    with app.state.sessionmaker() as db:
        for name, role in zip(("ana", "obi", "ada"), ROLES, strict=True):
            account = accounts.create_account(db, name=name, role=role, password=PASSWORD)
            live.tokens[role] = accounts.new_token(db, account)
        db.commit()
    try:
        yield live
    finally:
        server.should_exit = True
        thread.join(timeout=30)


# How long a page action may wait before the test calls it hung: the machine is shared and a loaded run
# can take tens of seconds for a screenshot or a click; what a test checks is the outcome, not the time.
HANG_GUARD_MS = 120_000


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: run `make test` (scripts/setup-browser.sh installs it)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        opened = b.new_context

        def new_context(**kw):  # Playwright's 30 s default is a wall-clock bound; ours is a hang guard
            context = opened(**kw)
            context.set_default_timeout(HANG_GUARD_MS)
            return context

        b.new_context = new_context
        try:
            yield b
        finally:
            b.close()


def sign_in(page, station: LiveStation, name: str, landing: str) -> None:
    page.goto(station.base + "/login")
    page.get_by_test_id("username").fill(name)
    page.get_by_test_id("password").fill(PASSWORD)
    page.get_by_test_id("sign-in").click()
    page.wait_for_url(station.base + landing)


def shot(page, name: str) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=False)
    return path


class OffOrigin:
    """Records every request a page makes that does not go to the station (its 3D view included)."""

    def __init__(self, station: LiveStation) -> None:
        self.allowed = station.origins()
        self.seen: list[str] = []
        self.outside: list[str] = []

    def __call__(self, request) -> None:
        url = request.url
        self.seen.append(url)
        if not (url.startswith(("data:", "blob:", "about:")) or any(
                url == o or url.startswith(o + "/") for o in self.allowed)
                or any(url.startswith(o.replace("http", "ws", 1) + "/") for o in self.allowed)):
            self.outside.append(url)
