"""Every page in a real Chromium: sign-in and landing, roles, CSRF, the e-stop, forms, nothing off-origin.

One station for the module. The 3D view (viser, software-rendered in headless Chromium: seconds of CPU
for each page that embeds it) is loaded for real where it is checked - every page with nothing leaving
the station, here, and tests/web/test_view.py - and answered with an empty page in the tests of the
console's other parts, which only need its frame there. Every wait is for a condition on the page or
the station, none for a fixed time.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import httpx
import pytest

from app.settings import Settings
from tests.app.conftest import free_port, wait_for
from tests.hold import client_snapshot, foot, hold_until
from tests.web.conftest import OffOrigin, serve, shot, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[object]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("web") / "data", viser_port=free_port(), _env_file=None)
    yield from serve(settings)


def _api(station, method: str, path: str, role: str = "experimenter", **kw) -> httpx.Response:
    return httpx.request(method, station.base + path, headers=station.headers(role), timeout=30, **kw)


def _without_the_3d_view(context, station) -> None:
    """The 3D view's frame gets an empty page (for tests of the console's other parts)."""
    context.route(re.compile(re.escape(station.base) + r"/view/.*"),
                  lambda route: route.fulfill(status=200, content_type="text/html",
                                              body="<!doctype html><title>3D view (not drawn in this test)</title>"))


# What shows that a page's live parts have filled in (from the API and the websockets), by path
VIEW_DRAWN = "(() => { const f = document.querySelector('[data-testid=view-3d]'); " \
             "return !!(f && f.contentDocument && f.contentDocument.querySelector('canvas')); })()"
# the console in this Chromium (no GPU) draws the plan view, not viser's scene (tests/web/test_view.py)
PLAN_DRAWN = "Number(document.querySelector('[data-testid=view-plan]').dataset.draws || 0) > 0"
FILLED = {
    "/experimenter/subjects/": " && ".join([
        "document.getElementById('pa-instruction').textContent !== 'Loading…'",
        "!document.querySelector('#st-loop span').textContent.includes('…')",
        "!document.querySelector('#st-pedal span:last-child').textContent.includes('…')",
        "Number(document.querySelector('[data-testid=force-plot]').dataset.draws || 0) > 0",
        "document.getElementById('trial-list').children.length > 0", PLAN_DRAWN]),
    "/subject?": "document.getElementById('s-instruction').textContent !== '' && " + VIEW_DRAWN,
    "/observer": "document.getElementById('obs-trial').textContent === 'No trial is running.'",
    "/admin": "!document.getElementById('studies').textContent.includes('Loading…') && "
              "document.getElementById('report-status').textContent !== 'Loading…' && "
              "document.getElementById('admin-trials').children.length > 0",
}


def _filled(page, path: str) -> None:
    page.wait_for_load_state("load")
    for prefix, condition in FILLED.items():
        if path.startswith(prefix):
            page.wait_for_function(f"() => {condition}")
    if not path.startswith(("/experimenter/subjects/", "/subject?")):
        page.wait_for_load_state("networkidle")


def _subject(station) -> dict:
    study = _api(station, "POST", "/api/studies", json={"name": f"pages {time.monotonic_ns()}"}).json()
    return _api(station, "POST", f"/api/studies/{study['id']}/subjects",
                json={"code": "P01", "sex": "female", "age": 31}).json()


@pytest.mark.parametrize(("width", "height"), [(1280, 800), (1024, 768)])
def test_every_page_signed_in_as_its_role_with_no_request_leaving_the_station(browser, station, width: int,
                                                                              height: int) -> None:
    subject = _subject(station)
    off = OffOrigin(station)
    size = f"{width}x{height}"
    for name, _role, landing, pages in (
        ("ana", "experimenter", "/experimenter",
         ["/experimenter", f"/experimenter/subjects/{subject['id']}", f"/subject?subject={subject['id']}"]),
        ("obi", "observer", "/observer", ["/observer"]),
        ("ada", "admin", "/admin", ["/admin"]),
    ):
        context = browser.new_context(viewport={"width": width, "height": height}, has_touch=width == 1024)
        page = context.new_page()
        page.on("request", off)
        errors: list[str] = []
        page.on("pageerror", lambda exc, errors=errors: errors.append(str(exc)))
        page.goto(station.base + "/login")
        shot(page, f"login-{size}")
        sign_in(page, station, name, landing)
        for path in pages:
            page.goto(station.base + path)
            _filled(page, path)  # live parts filled in (status, plot, next action, the 3D view drawn)
            shot(page, f"{path.strip('/').split('?')[0].replace('/', '-') or 'index'}-{size}")
            assert page.get_by_test_id("estop").is_visible(), path  # every page, the subject's screen too
        assert errors == [], errors
        context.close()
    assert off.seen, "no request was recorded"
    assert off.outside == [], off.outside


def _snapshot(station) -> dict:
    return _api(station, "GET", "/api/teleop/state").json()["snapshot"]


def test_the_console_shows_its_parts_and_the_estop_button_stops_the_arm(browser, station) -> None:
    subject = _subject(station)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    _without_the_3d_view(context, station)
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/experimenter/subjects/{subject['id']}")
    for testid in ("station-status", "next-action", "primary-action", "force-plot", "view-plan", "wrong-movement",
                   "trial-clock", "trial-list", "estop"):
        part = page.get_by_test_id(testid).first
        part.wait_for(state="visible")  # some are drawn once the page's first poll answers
        assert part.is_visible(), testid
    page.wait_for_function("Number(document.querySelector('[data-testid=force-plot]').dataset.draws || 0) > 10")
    # the arm's controller (the virtual one, over EGM) is answered, and its board's Mega is read (SPEC §5)
    page.wait_for_function("document.querySelector('#st-link-arm span:last-child').textContent.startsWith('EGM ·')")
    assert page.locator("#st-link-arm .dot").get_attribute("class") == "dot ok"
    page.wait_for_function("document.querySelector('#st-board span:last-child').textContent.includes('Hz')")
    # every column of the trial list shows at 1280x800 (it cut off collisions and eye checks): nothing to scroll
    page.wait_for_function("document.querySelector('#trial-list table') !== null")
    cut = page.evaluate("(() => { const w = document.getElementById('trial-list'); return w.scrollWidth - w.clientWidth; })()")
    assert cut <= 0, f"the trial list is {cut} px wider than its card"
    for column in ("collisions", "eye checks"):
        assert page.get_by_test_id("trial-list").get_by_role("columnheader", name=column).is_visible(), column
    # the arm is moving (a push on the virtual foot) when the e-stop is pressed
    with station.client() as api:
        hold_until(client_snapshot(api), *foot(api, fx=8.0), lambda s: s["command"][0] != 0.0)
    page.get_by_test_id("estop").click()  # the click returns once dispatched: the POST may still be on its way
    wait_for(lambda: _snapshot(station)["safety"]["estop"], 10)
    state = _snapshot(station)
    assert state["safety"]["estop"] is True and state["safety"]["stopped"] is True
    # 100 ticks of the loop later (its own clock: a stalled host cannot make this window empty) nothing moved
    wait_for(lambda: _snapshot(station)["ticks"] - state["ticks"] >= 100, 30, step=0.02)
    later = _snapshot(station)
    assert later["tcp_velocity_mm_s"] == [0.0, 0.0, 0.0] and later["tcp_mm"] == state["tcp_mm"]
    # released, it moves again only from neutral input: the e-stop is off, the foot still pushes, still stopped
    page.get_by_test_id("estop-reset").click()
    wait_for(lambda: not _snapshot(station)["safety"]["estop"], 10)
    released = _snapshot(station)
    wait_for(lambda: _snapshot(station)["ticks"] - released["ticks"] >= 100, 30, step=0.02)
    assert _snapshot(station)["safety"]["stopped"] is True
    # what latched it: the e-stop, or a frame that came late meanwhile on a loaded host (both stop the arm)
    assert _snapshot(station)["safety"]["latched_by"] in ("estop", "stale")
    # the status bar names the cause while the arm waits for neutral input (it said "stopped ()")
    page.wait_for_function("/^stopped \\((estop|stale)(; until the input is neutral)?\\)$/"
                           ".test(document.querySelector('#st-safety span').textContent)")
    assert page.get_by_test_id("estop-reset").is_hidden()  # the console shows the release
    _api(station, "PUT", "/api/virtual/foot", json={})
    wait_for(lambda: not _snapshot(station)["safety"]["stopped"], 30, step=0.05)  # released on neutral input
    # Escape is the e-stop's keyboard shortcut, from anywhere on the page
    page.keyboard.press("Escape")
    wait_for(lambda: _snapshot(station)["safety"]["estop"], 10)
    _api(station, "POST", "/api/teleop/estop/reset")
    context.close()


def test_the_subject_screen_beside_the_arm_has_its_estop_but_not_the_release(browser, station) -> None:
    """Issue #22: the screen the subject faces, beside the arm, stops it with its button or Esc; releasing
    the e-stop is the console's. The bar sits below the view, so the view is not covered."""
    subject = _subject(station)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    _without_the_3d_view(context, station)
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/subject?subject={subject['id']}")
    stop = page.get_by_test_id("estop")
    stop.wait_for(state="visible")
    assert page.get_by_test_id("estop-reset").count() == 0
    view = page.get_by_test_id("view-3d").bounding_box()
    bar = page.locator(".estop-box").bounding_box()
    assert view is not None and bar is not None and view["y"] + view["height"] <= bar["y"] + 0.5, (view, bar)
    shot(page, "subject-estop-1280")
    page.keyboard.press("Escape")
    wait_for(lambda: _snapshot(station)["safety"]["estop"], 10)
    _api(station, "POST", "/api/teleop/estop/reset")
    wait_for(lambda: not _snapshot(station)["safety"]["estop"], 10)
    stop.click()
    wait_for(lambda: _snapshot(station)["safety"]["estop"], 10)
    _api(station, "POST", "/api/teleop/estop/reset")
    context.close()


def test_the_consoles_screen_link_signs_a_monitor_in_for_that_subject_only_until_it_is_ended(browser, station) -> None:
    """Issue 23, finding 7: the subject's monitor, in a browser of its own, on a screen pass the console
    makes: that subject's screen and its e-stop, not the console; ended on the console, it says so."""
    subject = _subject(station)
    console_context = browser.new_context(viewport={"width": 1280, "height": 800})
    monitor_context = browser.new_context(viewport={"width": 1280, "height": 800})
    for context in (console_context, monitor_context):
        _without_the_3d_view(context, station)
    console = console_context.new_page()
    sign_in(console, station, "ana", "/experimenter")
    console.goto(f"{station.base}/experimenter/subjects/{subject['id']}")
    console.get_by_test_id("screen-link-make").click()
    link = console.get_by_test_id("screen-link-url")
    link.wait_for(state="visible")
    assert link.input_value().startswith(f"{station.base}/screen/")
    shot(console, "console-screen-link")
    monitor = monitor_context.new_page()
    next_action = f"/api/subjects/{subject['id']}/next-action"
    with monitor.expect_response(lambda r: r.url.endswith(next_action) and r.status == 200):
        monitor.goto(link.input_value())  # the screen reads its subject's next step on the pass
    assert monitor.url == f"{station.base}/subject?subject={subject['id']}"
    assert monitor.locator("header.topbar").count() == 0  # no way to the other pages from the chair
    monitor.keyboard.press("Escape")  # the screen beside the arm stops it
    wait_for(lambda: _snapshot(station)["safety"]["estop"], 10)
    _api(station, "POST", "/api/teleop/estop/reset")
    console_page = monitor_context.new_page()
    console_page.goto(f"{station.base}/experimenter/subjects/{subject['id']}")
    assert "the subject role may not" in console_page.inner_text("main")
    console_page.close()
    console.get_by_test_id("screen-link-end").click()
    console.get_by_text("The subject's screen is signed out.").wait_for()
    monitor.get_by_test_id("screen-ended").wait_for()  # at the screen's next poll (1 s)
    shot(monitor, "subject-screen-ended")
    assert "/login" not in monitor.url
    console_context.close()
    monitor_context.close()


def test_what_the_station_says_is_wrong_shows_under_the_top_bar_until_it_is_right_again(browser, station,
                                                                                         monkeypatch) -> None:
    """Issue 23, finding 2: health `degraded` (here the data folder's disk below its floor, the one thing
    faked: the free space the station reads) is said on every page of a role that reads health."""
    import shutil
    from collections import namedtuple

    from app.db import session as db_session

    usage = namedtuple("usage", "total used free")
    real = shutil.disk_usage
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    alert = page.get_by_test_id("health-alert")
    assert alert.is_hidden()
    monkeypatch.setattr(db_session.shutil, "disk_usage", lambda _p: usage(10**12, 0, 100 * 2**20))
    alert.wait_for(state="visible")  # at the page's next poll (5 s)
    assert "100 MB free" in alert.inner_text() and "STATION_MIN_FREE_MB" in alert.inner_text()
    shot(page, "experimenter-health-alert")
    monkeypatch.setattr(db_session.shutil, "disk_usage", real)
    alert.wait_for(state="hidden")
    context.close()


def test_roles_and_csrf_in_the_browser(browser, station) -> None:
    context = browser.new_context()
    page = context.new_page()
    sign_in(page, station, "obi", "/observer")
    response = page.goto(station.base + "/experimenter")
    assert response.status == 403 and "observer role may not" in page.content()
    # a request with the session cookie but without the CSRF header is refused; with it, it is let through
    status = page.evaluate("fetch('/api/teleop/estop', {method: 'POST'}).then(r => r.status)")
    assert status == 403
    status = page.evaluate("""fetch('/api/teleop/estop', {method: 'POST', headers: {'x-csrftoken':
        decodeURIComponent(document.cookie.match(/station_csrf=([^;]+)/)[1])}}).then(r => r.status)""")
    assert status == 200
    _api(station, "POST", "/api/teleop/estop/reset")
    # the observer's e-stop is there, but not its release
    page.goto(station.base + "/observer")
    assert page.get_by_test_id("estop").is_visible() and page.get_by_test_id("estop-reset").count() == 0
    context.close()


def test_creating_a_subject_shows_the_forms_messages(browser, station) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    _without_the_3d_view(context, station)  # the new subject's console opens at the end
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    page.get_by_test_id("study-name").fill(f"forms {time.monotonic_ns()}")
    page.get_by_test_id("create-study").click()
    page.wait_for_url("**/experimenter?study=*")
    page.get_by_test_id("create-subject").click()
    assert "A code is needed" in page.inner_text("[data-for=code]")
    assert "Choose one" in page.inner_text("[data-for=sex]")
    page.get_by_test_id("subject-code").fill("S01")
    page.get_by_test_id("subject-sex").select_option("male")
    page.get_by_test_id("subject-age").fill("200")
    page.get_by_test_id("create-subject").click()
    page.wait_for_selector("#errors .error")
    assert "age" in page.inner_text("#errors")
    shot(page, "experimenter-form-errors")
    page.get_by_test_id("subject-age").fill("40")
    page.get_by_test_id("create-subject").click()
    page.wait_for_url("**/experimenter/subjects/*")
    page.goto(page.url.split("/experimenter")[0] + "/experimenter")
    assert page.get_by_test_id("subject-S01").is_visible()  # the new subject is in the study's list
    context.close()


def test_a_correction_with_its_reason_from_the_console_is_audited(browser, station) -> None:
    subject = _subject(station)
    trial = _api(station, "POST", f"/api/subjects/{subject['id']}/trials",
                 json={"task": "wire", "interface": "buttons", "phase": "task"}).json()
    _api(station, "POST", f"/api/trials/{trial['id']}/finish", json={"outcome": "completed", "collisions_count": 4})
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    _without_the_3d_view(context, station)
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/experimenter/subjects/{subject['id']}")
    page.locator(f"[data-correct='{trial['id']}']").click()
    page.select_option("#correct-form select[name=field]", "collisions_count")
    page.fill("#correct-form input[name=value]", "3")
    page.fill("#correct-form input[name=reason]", "one collision counted twice")
    shot(page, "console-correction")
    page.get_by_role("button", name="Save correction").click()
    wait_for(lambda: _api(station, "GET", f"/api/trials/{trial['id']}").json()["collisions_count"] == 3, 10,
             step=0.1)  # the correction was saved
    audit = _api(station, "GET", "/api/audit", role="admin", params={"table": "trials", "row_id": trial["id"]}).json()
    assert [(e["who"], e["old_value"], e["new_value"], e["reason"]) for e in audit if e["field"] == "collisions_count"] \
        == [("ana", "4", "3", "one collision counted twice")]
    context.close()


def test_the_admin_creates_an_account_and_filters_the_audit_log(browser, station) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    sign_in(page, station, "ada", "/admin")
    page.get_by_test_id("account-name").fill("tab2")
    page.get_by_test_id("account-role").select_option("observer")
    page.get_by_test_id("account-password").fill("tablet-pass-2")
    page.get_by_test_id("create-account").click()
    page.wait_for_selector("[data-account=tab2]")
    # the account's actions look like buttons (they read as plain text): a visible border, not transparent
    for testid in ("account-toggle-tab2", "account-token-tab2"):
        border = page.get_by_test_id(testid).evaluate("b => getComputedStyle(b).borderTopColor")
        assert border not in ("rgba(0, 0, 0, 0)", "transparent"), (testid, border)
    # a token made here, seen used, and revoked here (issue 23 item 5): the script using it is refused
    page.get_by_test_id("account-token-tab2").click()
    token = page.locator("#token-out code").inner_text(timeout=10_000)
    with httpx.Client(base_url=station.base, timeout=30) as script:
        assert script.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 200
        page.get_by_test_id("account-tokens-tab2").click()
        row = page.locator("[data-testid^=token-row-]").first
        row.wait_for(timeout=10_000)
        assert row.locator("td").nth(2).inner_text() != "never", "its last use is shown"
        page.once("dialog", lambda dialog: dialog.accept())
        page.locator("[data-testid^=token-revoke-]").first.click()
        page.wait_for_function("document.querySelector('[data-testid^=token-row-]').textContent.includes('revoked')")
        assert script.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    shot(page, "admin-token-revoked")
    page.get_by_test_id("audit-filter-who").fill("ada")
    page.get_by_test_id("audit-filter-who").press("Enter")
    page.wait_for_function("""[...document.querySelectorAll('[data-testid=audit-table] tbody tr')]
        .every(r => r.children[1] && r.children[1].textContent === 'ada')""")
    rows = page.locator("[data-testid=audit-table] tbody tr")
    assert rows.count() >= 1 and "tab2 (observer)" in page.inner_text("[data-testid=audit-table]")
    shot(page, "admin-audit-filtered")
    other = browser.new_context().new_page()
    other.goto(station.base + "/login")
    other.get_by_test_id("username").fill("tab2")
    other.get_by_test_id("password").fill("tablet-pass-2")
    other.get_by_test_id("sign-in").click()
    other.wait_for_url(station.base + "/observer")
    other.context.close()
    context.close()
