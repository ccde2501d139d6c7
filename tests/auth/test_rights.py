"""The table of rights, enforced: every route, every role, allowed or refused; no route outside the table."""

from __future__ import annotations

import re

import pytest
from starlette.websockets import WebSocketDisconnect

from app.auth.rights import ACTIONS, ROLES, ROUTES, SCREEN_ROLE, may
from app.main import create_app
from app.settings import Settings
from tests.auth.conftest import all_routes
from tests.signin import WS_BASE, screen_client, token_for

CASES = [(method, path, role) for (method, path) in sorted(ROUTES) for role in (*ROLES, SCREEN_ROLE, None)]


def _url(path: str, subject_id: int | None = None) -> str:
    # an id nobody has: an allowed call gets 404/422 from the route itself, never 401/403; a screen pass
    # asks for its own subject (another subject's is refused: tests/auth/test_screen_pass.py)
    if subject_id is not None:
        path = path.replace("{subject_id}", str(subject_id))
    return re.sub(r"\{[^}]+\}", "999999", path)


def test_every_route_is_in_the_table_and_the_table_names_only_routes(tmp_path) -> None:
    app = create_app(Settings(data_dir=tmp_path, viser_port=0, _env_file=None))
    routes = all_routes(app)
    assert routes - set(ROUTES) == set(), "routes with no right: add them to app/auth/rights.py ROUTES"
    assert set(ROUTES) - routes == set(), "rights for routes that do not exist"
    assert set(ROUTES.values()) <= set(ACTIONS)


@pytest.fixture(scope="module")
def tokens(station) -> dict[str, str]:
    return {role: token_for(station.app.state.sessionmaker, role, f"rights-{role}") for role in ROLES}


@pytest.fixture(scope="module")
def screen(station, tokens) -> tuple[object, int]:
    """The subject's monitor on a screen pass of a subject of its own, and that subject's id."""
    experimenter = {"Authorization": f"Bearer {tokens['experimenter']}"}
    study = station.post("/api/studies", json={"name": "rights of a screen"}, headers=experimenter).json()
    sid = station.post(f"/api/studies/{study['id']}/subjects", json={"code": "R1", "sex": "male"},
                       headers=experimenter).json()["id"]
    made = station.post(f"/api/subjects/{sid}/screen-pass", headers=experimenter)
    assert made.status_code == 201, made.text
    return screen_client(station.app, made.json()["link"]), sid


@pytest.mark.parametrize(("method", "path", "role"), CASES,
                         ids=[f"{m} {p} {r or 'nobody'}" for m, p, r in CASES])
def test_route_allows_exactly_the_roles_of_its_action(station, tokens, screen, method: str, path: str,
                                                      role: str | None) -> None:
    action = ROUTES[(method, path)]
    allowed = may(role, action)
    client, url = station, _url(path)
    headers = {"Authorization": f"Bearer {tokens[role]}"} if role in tokens else {}
    if role == SCREEN_ROLE:
        client, sid = screen
        url = _url(path, sid)
    if method == "WS":
        if allowed:
            with client.websocket_connect(WS_BASE + url, headers=headers) as ws:
                assert isinstance(ws.receive_json(), dict)
        else:
            with pytest.raises(WebSocketDisconnect) as refused, client.websocket_connect(WS_BASE + url, headers=headers):
                pass
            assert refused.value.code == 1008
        return
    body = {"json": {}} if method in ("POST", "PUT", "PATCH") else {}
    response = client.request(method, url, headers=headers, follow_redirects=False, **body)
    if allowed:
        assert response.status_code not in (401, 403), (response.status_code, response.text)
    elif role is None:
        assert response.status_code == 401, response.text
        assert "sign in" in response.json()["detail"]
    else:
        assert response.status_code == 403, response.text
        assert f"the {role} role may not" in response.json()["detail"]


def test_the_observer_records_eye_checks_and_notes_but_not_a_wrong_movement(station, tokens) -> None:
    observer = {"Authorization": f"Bearer {tokens['observer']}"}
    experimenter = {"Authorization": f"Bearer {tokens['experimenter']}"}
    study = station.post("/api/studies", json={"name": "observer rights"}, headers=experimenter).json()
    subject = station.post(f"/api/studies/{study['id']}/subjects", json={"code": "R01", "sex": "male"},
                           headers=experimenter).json()
    trial = station.post(f"/api/subjects/{subject['id']}/trials", json={"task": "peg", "interface": "pedal",
                         "phase": "task"}, headers=experimenter)
    assert trial.status_code == 201, trial.text  # eye checks go to the running trial
    refused = station.post("/api/events", json={"type": "wrong_movement", "source": "observer"}, headers=observer)
    assert refused.status_code == 403 and "observer role may not run" in refused.json()["detail"]
    assert station.post("/api/events", json={"type": "eye_check_start", "source": "observer"},
                        headers=observer).status_code == 201
    assert station.post("/api/events", json={"type": "note", "text": "subject sneezed", "source": "observer"},
                        headers=observer).status_code == 201
    assert station.post("/api/events", json={"type": "wrong_movement"}, headers=experimenter).status_code == 201
    station.post(f"/api/trials/{trial.json()['id']}/interrupt", json={"reason": "test over"}, headers=experimenter)


@pytest.mark.parametrize("page", ["/experimenter", "/observer", "/admin", "/subject", "/"])
def test_a_browser_not_signed_in_is_sent_to_the_sign_in_page_and_back(station, page: str) -> None:
    response = station.get(page, headers={"Accept": "text/html"}, follow_redirects=False)
    assert response.status_code == 303
    assert response.headers["location"] == "/login?next=" + page.replace("/", "%2F")
