"""The 3D view behind the sign-in: viser on loopback only, relayed by the station under /view/, in Chromium.

viser itself has no sign-in, so its port must not be reachable from other hosts and the pages must reach
it through the station: a request without a session is refused, a signed-in page loads viser's client
from /view/, its websocket connects through the station and the scene keeps streaming while the arm moves.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from app.settings import Settings
from app.sim.irb120 import forward_kinematics
from app.sim.kinematics import ArmConfig
from app.transforms import rot_z
from tests.app.conftest import free_port, wait_for
from tests.web.conftest import OffOrigin, serve, shot, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[object]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("view") / "data", viser_port=free_port(),
                        pedal_port="virtual", buttons_port="none", _env_file=None)
    yield from serve(settings)


def _listening(port: int) -> list[str]:
    """The local addresses (hex, as /proc/net/tcp{,6} write them) of the sockets listening on ``port``."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            address, _, hex_port = fields[1].partition(":")
            if int(hex_port, 16) == port and fields[3] == "0A":  # 0A: LISTEN
                out.append(address)
    return out


def _wait_for_view(station) -> None:
    deadline = time.monotonic() + 60
    while httpx.get(station.base + "/view/", headers=station.headers("observer"), timeout=10).status_code != 200:
        assert time.monotonic() < deadline, "the 3D view never answered through the station"
        time.sleep(0.2)


def test_the_view_listens_on_loopback_only_and_is_refused_without_a_sign_in(station) -> None:
    _wait_for_view(station)
    listening = _listening(station.viser_port)
    assert listening == ["0100007F"], listening  # 127.0.0.1 only: no other host reaches viser's own port
    anonymous = httpx.get(station.base + "/view/", timeout=10)
    assert anonymous.status_code == 401 and "sign in" in anonymous.json()["detail"]
    browser_like = httpx.get(station.base + "/view/", headers={"accept": "text/html"}, timeout=10)
    assert browser_like.status_code == 303 and browser_like.headers["location"].startswith("/login?next=")
    for role in ("experimenter", "observer", "admin"):  # any signed-in role may watch
        page = httpx.get(station.base + "/view/", headers=station.headers(role), timeout=10)
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "<title>Viser</title>" in page.text


def test_a_websocket_to_the_view_without_a_sign_in_is_closed(station) -> None:
    from starlette.testclient import TestClient

    client = TestClient(station.app, base_url="http://127.0.0.1")
    with pytest.raises(WebSocketDisconnect) as refused, client.websocket_connect("ws://127.0.0.1/view"):
        pass
    assert refused.value.code == 1008


def test_a_signed_in_page_shows_the_view_through_the_station_and_it_updates(browser, station) -> None:
    _wait_for_view(station)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    off = OffOrigin(station)
    page.on("request", off)
    sockets: list[object] = []
    frames: list[float] = []

    def opened(ws) -> None:
        sockets.append(ws)
        ws.on("framereceived", lambda _payload: frames.append(time.monotonic()))

    page.on("websocket", opened)
    study = httpx.post(station.base + "/api/studies", json={"name": "view"}, headers=station.headers(), timeout=10)
    subject = httpx.post(f"{station.base}/api/studies/{study.json()['id']}/subjects",
                         json={"code": "V01", "sex": "male"}, headers=station.headers(), timeout=10).json()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/experimenter/subjects/{subject['id']}")  # the console embeds the view
    page.get_by_test_id("view-mode-3d").click()  # Chromium here draws WebGL in software: auto is the plan
    assert page.get_by_test_id("view-3d").get_attribute("src") == "/view/"
    deadline = time.monotonic() + 60
    while not any(ws.url.endswith("/view") for ws in sockets) or len(frames) < 5:
        assert time.monotonic() < deadline, f"no websocket through /view: {[ws.url for ws in sockets]}"
        page.wait_for_timeout(200)  # polling interval (Playwright delivers the page's events meanwhile)
    view_ws = next(ws for ws in sockets if ws.url.endswith("/view"))
    assert view_ws.url == station.base.replace("http", "ws", 1) + "/view" and not view_ws.is_closed()
    page.frame_locator("[data-testid=view-3d]").locator("canvas").first.wait_for()  # viser drew its scene
    shot(page, "view-through-the-station")
    # the view keeps updating: the arm moves under a push on the virtual foot and frames keep coming
    before = len(frames)
    httpx.put(station.base + "/api/virtual/foot", json={"fx": 8.0}, headers=station.headers(), timeout=10)
    deadline = time.monotonic() + 60
    while len(frames) - before < 10:
        assert time.monotonic() < deadline, f"the view stopped streaming: {len(frames) - before} frames in 60 s"
        page.wait_for_timeout(100)  # polling interval (Playwright delivers the page's events meanwhile)
    httpx.put(station.base + "/api/virtual/foot", json={}, headers=station.headers(), timeout=10)
    assert len(frames) - before >= 10, (before, len(frames))
    assert not view_ws.is_closed()
    assert off.outside == [], off.outside
    assert all(not u.startswith(f"http://127.0.0.1:{station.viser_port}") for u in off.seen)
    context.close()


def _flange_world(q: list[float]) -> np.ndarray:
    """The flange in the world, as the simulation has it: the DH chain turned by the base yaw."""
    return rot_z(ArmConfig().base_yaw_rad) @ forward_kinematics(np.asarray(q))[:3, 3]


def test_without_a_gpu_the_console_draws_the_plan_view_and_the_3d_view_is_a_click_away(browser, station) -> None:
    """Issue 22: viser's scene in software WebGL took 81 % of a core and slowed every click; here the console
    chooses the plan view by itself (this Chromium has no GPU), draws the arm where the loop has it, and
    switches to the 3D scene and back on a click, keeping the choice in the browser."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    requested: list[str] = []
    page.on("request", lambda r: requested.append(r.url))
    study = httpx.post(station.base + "/api/studies", json={"name": "plan"}, headers=station.headers(), timeout=10)
    subject = httpx.post(f"{station.base}/api/studies/{study.json()['id']}/subjects",
                         json={"code": "V02", "sex": "female"}, headers=station.headers(), timeout=10).json()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/experimenter/subjects/{subject['id']}")
    plan = page.get_by_test_id("view-plan")
    page.wait_for_function("Number(document.querySelector('[data-testid=view-plan]').dataset.draws || 0) > 0")
    assert plan.is_visible() and not page.get_by_test_id("view-3d").is_visible()
    assert "software" in page.get_by_test_id("view-why").inner_text()
    assert page.get_by_test_id("view-mode-auto").get_attribute("aria-pressed") == "true"
    assert not any(u.startswith(station.base + "/view/") for u in requested), "the 3D scene was not loaded"
    assert plan.get_attribute("data-board") == "peg:0"

    def drawn_flange() -> np.ndarray:
        return np.array(json.loads(plan.get_attribute("data-flange") or "[NaN, NaN, NaN]"))

    def state() -> dict:
        return httpx.get(station.base + "/api/teleop/state", headers=station.headers(), timeout=10).json()["snapshot"]

    # from the home pose, clear of the workspace's walls: the module's earlier view test leaves the arm
    # where its pushes took it, and a push into a wall there is a workspace stop the arm holds until the
    # foot is back at neutral (a loaded run met exactly that)
    httpx.put(station.base + "/api/virtual/foot", json={}, headers=station.headers(), timeout=10)
    home = httpx.post(station.base + "/api/teleop/reset-arm", headers=station.headers(), timeout=120)
    assert home.status_code == 200, home.text
    wait_for(lambda: not state()["safety"]["stopped"], 30, step=0.1)
    # the page's DH chain puts the flange where the simulation's does, for the loop's joints (to the
    # 0.01 mm the page rounds to)
    wait_for(lambda: np.allclose(drawn_flange(), _flange_world(state()["q_rad"]), atol=0.011), 20, step=0.1)
    shot(page, "console-plan-view")
    # it follows the arm: a push to the right moves the drawn flange right
    x0 = drawn_flange()[0]
    httpx.put(station.base + "/api/virtual/foot", json={"fx": 8.0}, headers=station.headers(), timeout=10)
    try:
        wait_for(lambda: drawn_flange()[0] > x0 + 5, 60, step=0.1)
    finally:
        httpx.put(station.base + "/api/virtual/foot", json={}, headers=station.headers(), timeout=10)

    page.get_by_test_id("view-mode-3d").click()
    frame = page.get_by_test_id("view-3d")
    frame.wait_for(state="visible")
    assert frame.get_attribute("src") == "/view/" and not plan.is_visible()
    page.reload()
    frame.wait_for(state="visible")  # the choice is kept in this browser
    assert page.get_by_test_id("view-mode-3d").get_attribute("aria-pressed") == "true"
    assert "your choice" in page.get_by_test_id("view-why").inner_text()
    page.get_by_test_id("view-mode-auto").click()
    plan.wait_for(state="visible")
    assert frame.get_attribute("src") == "about:blank"  # the 3D scene is unloaded, not only hidden
    context.close()
