"""The subject's monitor on a screen pass (issue 23, finding 7): signed in for one subject's screen, its
questionnaire and the e-stop, nothing else; the console makes it, the experimenter ends it, and the record
says who did what (docs/ACCOUNTS.md)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.signin import BASE_URL, bearer, screen_client

pytestmark = pytest.mark.integration  # the module's station (tests/auth/conftest.py)


@pytest.fixture(scope="module")
def experimenter(station) -> dict[str, str]:
    return bearer(station.app.state.sessionmaker, "experimenter", "screen-experimenter")


def _subject(station, experimenter, code: str) -> int:
    study = station.post("/api/studies", json={"name": f"screen {code}"}, headers=experimenter).json()
    return station.post(f"/api/studies/{study['id']}/subjects", json={"code": code, "sex": "female"},
                        headers=experimenter).json()["id"]


def _pass(station, experimenter, sid: int) -> tuple[int, str]:
    made = station.post(f"/api/subjects/{sid}/screen-pass", headers=experimenter)
    assert made.status_code == 201, made.text
    assert made.json()["subject_id"] == sid and made.json()["link"].startswith("/screen/")
    return made.json()["id"], made.json()["link"]


def _audit(station, sid_pass: int) -> list[tuple[str, str | None, str | None]]:
    admin = bearer(station.app.state.sessionmaker, "admin", "screen-admin")
    rows = station.get("/api/audit", params={"table": "screen_passes", "row_id": sid_pass}, headers=admin).json()
    return [(r["action"], r["field"], r["reason"]) for r in rows]


def test_a_screen_pass_reaches_its_subjects_screen_questionnaire_and_the_estop_only(station, experimenter) -> None:
    sid, other = _subject(station, experimenter, "K1"), _subject(station, experimenter, "K2")
    _id, link = _pass(station, experimenter, sid)
    monitor = screen_client(station.app, link)
    # the cookie signs the monitor in; the link itself is spent
    assert TestClient(station.app, base_url=BASE_URL).get(link, follow_redirects=False).status_code == 404
    assert monitor.cookies.get("station_screen")
    page = monitor.get("/subject", headers={"accept": "text/html"})
    assert page.status_code == 200 and '"kiosk": true' in page.text
    assert f'"subject_id": {sid}' in page.text
    assert monitor.get(f"/api/subjects/{sid}/next-action").status_code == 200
    assert monitor.get(f"/api/subjects/{sid}/running").status_code == 200
    answers = monitor.post(f"/api/subjects/{sid}/questionnaires", json={"interface": "pedal", "answers": {}})
    assert answers.status_code == 422, answers.text  # the questionnaire's own check, not a refusal
    assert monitor.post("/api/teleop/estop").status_code == 200  # the screen beside the arm stops it
    assert station.post("/api/teleop/estop/reset", headers=experimenter).status_code == 200
    with monitor.websocket_connect("ws://127.0.0.1/ws/state") as ws:
        assert isinstance(ws.receive_json(), dict)
    # nothing else: not another subject, not the records, not the console, not the arm
    for method, path in (("GET", f"/api/subjects/{other}/next-action"), ("GET", f"/subject?subject={other}"),
                         ("POST", f"/api/subjects/{other}/questionnaires"), ("GET", f"/api/subjects/{sid}/trials"),
                         ("GET", f"/api/subjects/{sid}"), ("GET", "/experimenter"), ("GET", "/api/observer/trial"),
                         ("POST", f"/api/subjects/{sid}/trials"), ("POST", "/api/events"),
                         ("POST", "/api/teleop/estop/reset"), ("POST", f"/api/subjects/{sid}/screen-pass"),
                         ("GET", "/api/export/all.zip"), ("GET", "/api/health")):
        r = monitor.request(method, path, json={} if method == "POST" else None)
        assert r.status_code == 403, (method, path, r.status_code, r.text)
        assert "subject" in r.json()["detail"], r.text
    # a state-changing request with the screen's cookie needs the page's CSRF token, as a session's does
    without = TestClient(station.app, base_url=BASE_URL, cookies={"station_screen": monitor.cookies["station_screen"]})
    assert without.post("/api/teleop/estop").status_code == 403
    assert without.get(f"/api/subjects/{sid}/next-action").status_code == 200


def test_the_experimenter_ends_the_screen_and_a_new_link_replaces_the_old_one(station, experimenter) -> None:
    sid = _subject(station, experimenter, "K3")
    first_id, link = _pass(station, experimenter, sid)
    first = screen_client(station.app, link)
    assert first.get(f"/api/subjects/{sid}/next-action").status_code == 200
    second_id, link = _pass(station, experimenter, sid)  # one monitor per subject: the first one ends
    second = screen_client(station.app, link)
    assert first.get(f"/api/subjects/{sid}/next-action").status_code == 401
    assert second.get(f"/api/subjects/{sid}/next-action").status_code == 200
    ended = station.post(f"/api/subjects/{sid}/screen-pass/end", headers=experimenter)
    assert ended.status_code == 200 and ended.json()["ended"] == [second_id], ended.text
    assert second.get(f"/api/subjects/{sid}/next-action").status_code == 401
    page = second.get("/subject", headers={"accept": "text/html"}, follow_redirects=False)
    assert page.status_code == 303 and page.headers["location"].startswith("/login")
    assert station.post(f"/api/subjects/{sid}/screen-pass/end", headers=experimenter).json()["ended"] == []
    # the record: made, opened, replaced; made, opened, ended on the console, by whom and why
    assert _audit(station, first_id) == [("create", None, None), ("update", "opened_at", "opened from testclient"),
                                         ("update", "ended_at", "replaced by a new screen pass")]
    assert _audit(station, second_id)[-1] == ("update", "ended_at", "ended on the console")


def test_a_forged_or_unknown_screen_cookie_signs_no_one_in(station, experimenter) -> None:
    sid = _subject(station, experimenter, "K4")
    for value in ("forged", "eyJrIjoieCJ9.Z0000.abc"):
        forged = TestClient(station.app, base_url=BASE_URL, cookies={"station_screen": value})
        assert forged.get(f"/api/subjects/{sid}/next-action").status_code == 401
    assert TestClient(station.app, base_url=BASE_URL).get("/screen/not-a-link", follow_redirects=False).status_code == 404
