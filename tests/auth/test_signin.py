"""Sign-in, sessions, CSRF, Origin and Host checks, the first start's link and `python -m app users`."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from starlette.websockets import WebSocketDisconnect

from app.auth import accounts
from app.db.models import Account, WebSession
from app.main import create_app
from app.settings import Settings
from tests.signin import BASE_URL, WS_BASE, token_for, users_command

REPO = Path(__file__).resolve().parents[2]
PASSWORD = "correct horse battery"


def _account(station: TestClient, name: str, role: str, password: str = PASSWORD) -> None:
    with station.app.state.sessionmaker() as db:
        accounts.create_account(db, name=name, role=role, password=password)
        db.commit()


def _signed_in(station: TestClient, name: str, role: str) -> TestClient:
    """A second browser-like client of the same station, signed in with the form."""
    _account(station, name, role)
    client = TestClient(station.app, base_url=BASE_URL)
    response = client.post("/login", data={"username": name, "password": PASSWORD}, follow_redirects=False)
    assert response.status_code == 303, response.text
    return client


def test_each_role_lands_on_its_page_with_an_httponly_strict_session_cookie(station) -> None:
    for name, role, page in (("ana", "experimenter", "/experimenter"), ("obi", "observer", "/observer"),
                             ("ada", "admin", "/admin")):
        _account(station, name, role)
        client = TestClient(station.app, base_url=BASE_URL)
        response = client.post("/login", data={"username": name, "password": PASSWORD}, follow_redirects=False)
        assert (response.status_code, response.headers["location"]) == (303, page)
        cookie = next(c for c in response.headers.get_list("set-cookie") if c.startswith("station_session="))
        assert "HttpOnly" in cookie and "SameSite=strict" in cookie
        assert client.get("/api/me").json() == {"name": name, "role": role, "via": "session"}


def test_over_https_both_cookies_are_secure_and_over_http_neither(station) -> None:
    """The CSRF cookie was never `Secure`, even behind https, while the session cookie was (item 9)."""
    _account(station, "sec", "experimenter")
    for scheme, secure in (("https", True), ("http", False)):
        client = TestClient(station.app, base_url=f"{scheme}://127.0.0.1")
        page = client.get("/login")
        csrf = next(c for c in page.headers.get_list("set-cookie") if c.startswith("station_csrf="))
        signed = client.post("/login", data={"username": "sec", "password": PASSWORD}, follow_redirects=False)
        session = next(c for c in signed.headers.get_list("set-cookie") if c.startswith("station_session="))
        assert ("; secure" in csrf.lower()) is secure and ("; secure" in session.lower()) is secure, (csrf, session)
        token = client.cookies.get("station_csrf")
        assert client.post("/api/teleop/estop/reset", headers={"x-csrftoken": token}).status_code != 403


@pytest.mark.parametrize(("next_page", "role", "lands"), [
    ("/experimenter/subjects/1", "experimenter", "/experimenter/subjects/1"),  # a page with an id in its path
    ("/replay/7?at=2", "experimenter", "/replay/7?at=2"),
    ("/experimenter/subjects/1", "observer", "/observer"),  # not a page of its role: its own landing
    ("/api/teleop/state", "experimenter", "/experimenter"),  # not a page
    ("//elsewhere.example/experimenter", "experimenter", "/experimenter"),  # not this station
    ("/experimenter/subjects/1/../../admin", "experimenter", "/experimenter"),  # no route of the table
])
def test_signing_in_goes_back_to_the_page_that_asked_for_it(station, next_page: str, role: str, lands: str) -> None:
    name = f"n{abs(hash((next_page, role))) % 10**8}"
    _account(station, name, role)
    client = TestClient(station.app, base_url=BASE_URL)
    response = client.post("/login", data={"username": name, "password": PASSWORD, "next": next_page},
                           follow_redirects=False)
    assert (response.status_code, response.headers["location"]) == (303, lands)


def test_a_wrong_password_is_refused_with_a_message(station) -> None:
    _account(station, "bea", "experimenter")
    client = TestClient(station.app, base_url=BASE_URL)
    response = client.post("/login", data={"username": "bea", "password": "not it at all"})
    assert response.status_code == 401 and "Wrong name or password" in response.text
    assert client.get("/api/me").status_code == 401


def test_a_state_changing_request_with_the_cookie_needs_the_csrf_token(station) -> None:
    client = _signed_in(station, "carl", "experimenter")
    refused = client.post("/api/teleop/estop")
    assert refused.status_code == 403 and "CSRF" in refused.text
    token = client.cookies.get("station_csrf")
    assert token
    assert client.post("/api/teleop/estop", headers={"x-csrftoken": token}).status_code != 403
    assert client.post("/api/teleop/estop", headers={"x-csrftoken": token + "x"}).status_code == 403


def test_the_measured_cross_origin_estop_reset_is_refused(station) -> None:
    # the issue's measurement: a text/plain POST from another site used to reset the e-stop
    client = _signed_in(station, "dora", "experimenter")
    response = client.post("/api/teleop/estop/reset", content=b"x",
                           headers={"Origin": "http://evil.example", "content-type": "text/plain"})
    assert response.status_code == 403 and "cross-origin" in response.text
    anonymous = TestClient(station.app, base_url=BASE_URL)
    assert anonymous.post("/api/teleop/estop/reset", content=b"x",
                          headers={"content-type": "text/plain"}).status_code == 401


def test_an_unknown_host_is_refused(station) -> None:
    token = token_for(station.app.state.sessionmaker, "experimenter", "host-test")
    response = station.get("/api/health", headers={"Host": "evil.example", "Authorization": f"Bearer {token}"})
    assert response.status_code == 400 and "not allowed" in response.text


def test_websockets_need_a_sign_in_and_the_stations_origin(station) -> None:
    client = _signed_in(station, "eve", "experimenter")
    with client.websocket_connect(WS_BASE + "/ws/state", headers={"Origin": "http://127.0.0.1"}) as ws:
        assert isinstance(ws.receive_json(), dict)
    for headers, c in (({"Origin": "http://evil.example"}, client), ({}, TestClient(station.app))):
        with pytest.raises(WebSocketDisconnect) as refused, c.websocket_connect(WS_BASE + "/ws/state",
                                                                                headers=headers):
            pass
        assert refused.value.code == 1008


def test_the_audit_names_the_account_not_the_header(station) -> None:
    token = token_for(station.app.state.sessionmaker, "experimenter", "fay")
    auth = {"Authorization": f"Bearer {token}"}
    study = station.post("/api/studies", json={"name": "audit who"}, headers={**auth, "X-Station-User": "mallory"})
    assert study.status_code == 201
    admin = {"Authorization": f"Bearer {token_for(station.app.state.sessionmaker, 'admin', 'gus')}"}
    entries = station.get("/api/audit", params={"table": "studies", "row_id": study.json()["id"]},
                          headers=admin).json()
    assert [e["who"] for e in entries] == ["fay"]


def test_a_disabled_account_loses_its_session_and_tokens(station) -> None:
    client = _signed_in(station, "hal", "experimenter")
    token = token_for(station.app.state.sessionmaker, "experimenter", "hal")
    admin = {"Authorization": f"Bearer {token_for(station.app.state.sessionmaker, 'admin', 'ivy')}"}
    assert station.patch("/api/accounts/hal", json={"disabled": True}, headers=admin).status_code == 200
    assert client.get("/api/me").status_code == 401
    assert station.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    # enabled again: neither the old sign-in nor the old token comes back (item 4)
    assert station.patch("/api/accounts/hal", json={"disabled": False}, headers=admin).status_code == 200
    assert client.get("/api/me").status_code == 401
    assert station.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    assert _login(station, "hal").get("/api/me").status_code == 200, "a new sign-in works"


def _login(station: TestClient, name: str) -> TestClient:
    client = TestClient(station.app, base_url=BASE_URL)
    assert client.post("/login", data={"username": name, "password": PASSWORD}, follow_redirects=False).status_code == 303
    return client


def _replayed(client: TestClient, station: TestClient) -> TestClient:
    """Another client holding a copy of ``client``'s cookies (someone who copied them)."""
    copy = TestClient(station.app, base_url=BASE_URL)
    for name, value in client.cookies.items():
        copy.cookies.set(name, value)
    return copy


def test_signing_out_ends_the_session_on_the_station(station) -> None:
    """The cookie replayed after `POST /logout` signed in (and e-stopped) for the rest of its 12 h."""
    client = _signed_in(station, "jon", "experimenter")
    other_device = _login(station, "jon")  # the same account on a second screen stays signed in
    copy = _replayed(client, station)
    assert copy.get("/api/me").status_code == 200
    csrf = client.cookies.get("station_csrf")
    assert client.post("/logout", headers={"x-csrftoken": csrf}, follow_redirects=False).status_code == 303
    assert copy.get("/api/me").status_code == 401
    assert copy.post("/api/teleop/estop", headers={"x-csrftoken": csrf}).status_code == 401
    assert other_device.get("/api/me").status_code == 200


def test_a_password_change_ends_every_session_of_the_account(station) -> None:
    client = _signed_in(station, "kim", "experimenter")
    copy = _replayed(client, station)
    admin = {"Authorization": f"Bearer {token_for(station.app.state.sessionmaker, 'admin', 'lea')}"}
    changed = station.patch("/api/accounts/kim", json={"password": "a new one, long enough"}, headers=admin)
    assert changed.status_code == 200, changed.text
    assert client.get("/api/me").status_code == 401 and copy.get("/api/me").status_code == 401
    with station.app.state.sessionmaker() as db:
        whys = db.scalars(select(WebSession.ended_why).join(Account, Account.id == WebSession.account_id)
                          .where(Account.name == "kim")).all()
    assert whys == ["password changed"]


@pytest.mark.integration  # a station process
def test_the_first_start_logs_a_one_time_link_that_creates_the_admin(tmp_path, caplog) -> None:
    settings = Settings(data_dir=tmp_path / "data", viser_port=0, pedal_port="none", buttons_port="none",
                        _env_file=None)
    with caplog.at_level(logging.WARNING, logger="app.main"), TestClient(create_app(settings),
                                                                          base_url=BASE_URL) as client:
        link = re.search(r"http://127\.0\.0\.1:8000(/auth/first\?token=\S+)", caplog.text)
        assert link, caplog.text
        assert client.get("/api/me").status_code == 401  # nothing is open
        assert "Create the admin account" in client.get(link.group(1)).text
        token = link.group(1).split("=", 1)[1]
        created = client.post("/auth/first", data={"token": token, "username": "root", "password": PASSWORD},
                              follow_redirects=False)
        assert (created.status_code, created.headers["location"]) == (303, "/admin")
        assert client.get("/api/me").json()["role"] == "admin"
        again = TestClient(client.app, base_url=BASE_URL).post(
            "/auth/first", data={"token": token, "username": "root2", "password": PASSWORD})
        assert again.status_code == 410


def _users_process(data: Path, *args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    """`python -m app users ...` as a lab runs it, in a process of its own."""
    env = {**os.environ, "STATION_DATA_DIR": str(data)}
    return subprocess.run([sys.executable, "-m", "app", "users", *args], input=stdin, capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=120)


def _users(data: Path, *args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    """The same command in this process (tests/signin.py users_command)."""
    code, out, err = users_command(list(args), {**os.environ, "STATION_DATA_DIR": str(data)}, stdin)
    return subprocess.CompletedProcess(["python", "-m", "app", "users", *args], code, out, err)


@pytest.mark.integration  # `python -m app users` as a process
def test_the_users_command_adds_lists_issues_tokens_and_disables(tmp_path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    added = _users_process(data, "add", "Lab-Script", "--role", "observer", stdin=PASSWORD + "\n")
    assert added.returncode == 0, added.stderr
    assert _users(data, "add", "lab-script", "--role", "admin", stdin=PASSWORD + "\n").returncode == 1
    assert _users(data, "add", "short", "--role", "admin", stdin="abc\n").returncode == 1
    token = _users(data, "token", "lab-script")
    assert token.returncode == 0 and token.stdout.startswith("stn_")
    assert _users(data, "list").stdout.split() == ["lab-script", "observer", "active", "password"]
    settings = Settings(data_dir=data, viser_port=0, pedal_port="none", buttons_port="none", _env_file=None)
    with TestClient(create_app(settings), base_url=BASE_URL) as client:
        auth = {"Authorization": f"Bearer {token.stdout.strip()}"}
        assert client.get("/api/me", headers=auth).json()["name"] == "lab-script"
        assert client.post("/login", data={"username": "lab-script", "password": PASSWORD},
                           follow_redirects=False).headers["location"] == "/observer"
        assert _users(data, "disable", "lab-script").returncode == 0
        assert client.get("/api/me", headers=auth).status_code == 401


def test_an_admin_lists_and_revokes_a_token_and_the_audit_says_so(station) -> None:
    """`revoked` was never set: no route, no command (item 5). Now each token is listed with when it was
    made and last used, and revoking it ends it for good."""
    admin = {"Authorization": f"Bearer {token_for(station.app.state.sessionmaker, 'admin', 'max')}"}
    made = station.post("/api/accounts", json={"name": "robot", "role": "observer", "password": None}, headers=admin)
    assert made.status_code == 201, made.text
    first, second = (station.post("/api/accounts/robot/tokens", headers=admin).json()["token"] for _ in range(2))
    assert station.get("/api/me", headers={"Authorization": f"Bearer {first}"}).status_code == 200
    listed = station.get("/api/accounts/robot/tokens", headers=admin).json()
    assert [t["revoked"] for t in listed] == [False, False]
    assert listed[0]["last_used_at"] is not None and listed[1]["last_used_at"] is None
    assert first not in str(listed) and second not in str(listed), "a token is shown once, when made"
    one = listed[0]["id"]
    revoked = station.post(f"/api/accounts/robot/tokens/{one}/revoke", headers=admin)
    assert revoked.status_code == 200 and revoked.json()["revoked"] is True
    assert station.post(f"/api/accounts/robot/tokens/{one}/revoke", headers=admin).status_code == 200, "again: no change"
    assert station.get("/api/me", headers={"Authorization": f"Bearer {first}"}).status_code == 401
    assert station.get("/api/me", headers={"Authorization": f"Bearer {second}"}).status_code == 200
    assert station.post("/api/accounts/robot/tokens/999999/revoke", headers=admin).status_code == 404
    audit = station.get("/api/audit", params={"table": "api_tokens"}, headers=admin).json()
    revocations = [e for e in audit if e.get("field") == "revoked"]
    assert [(e["who"], e["row_id"]) for e in revocations] == [("max", one)], "audited once"
    observer = {"Authorization": f"Bearer {second}"}
    assert station.get("/api/accounts/robot/tokens", headers=observer).status_code == 403


def test_the_users_command_lists_and_revokes_tokens(tmp_path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    assert _users(data, "add", "bot", "--role", "observer", "--no-password").returncode == 0
    tokens = [_users(data, "token", "bot").stdout.strip() for _ in range(3)]
    listed = _users(data, "tokens", "bot").stdout.splitlines()
    assert [line.split("\t")[3] for line in listed] == ["active"] * 3
    first = listed[0].split("\t")[0]
    assert _users(data, "revoke", "bot", "--token", first).stdout.strip() == f"revoked 1 token(s) of bot: {first}"
    assert _users(data, "revoke", "bot", "--token", "999999").returncode == 1
    assert _users(data, "revoke", "bot").stdout.startswith("revoked 2 token(s) of bot")
    assert [line.split("\t")[3] for line in _users(data, "tokens", "bot").stdout.splitlines()] == ["revoked"] * 3
    from app.db.session import make_engine, make_sessionmaker

    engine = make_engine(Settings(data_dir=data, _env_file=None).db_url)
    try:
        with make_sessionmaker(engine)() as db:
            assert [accounts.actor_of_token(db, t) for t in tokens] == [None] * 3, "none signs in any more"
    finally:
        engine.dispose()


def test_wrong_passwords_in_a_row_lock_the_account_without_hashing_until_an_admin_unlocks_it(station, monkeypatch) -> None:
    """50 wrong passwords were 50 × 401 and the right one was accepted right after (item 6). Now the sixth
    wrong one locks the account; a locked sign-in is a 429 at once, the right password too, and costs no
    hash; the refusals are audited; an admin's unlock lets the right password in."""
    _account(station, "pia", "experimenter")
    hashes = []
    real = accounts._hasher
    class Counting(type(real)):  # the same hasher, counting its work
        def verify(self, *a, **k):
            hashes.append("verify")
            return real.verify(*a, **k)

        def hash(self, *a, **k):
            hashes.append("hash")
            return real.hash(*a, **k)

    monkeypatch.setattr(accounts, "_hasher", Counting())
    client = TestClient(station.app, base_url=BASE_URL)
    codes = [client.post("/login", data={"username": "pia", "password": f"guess {i}"}).status_code for i in range(6)]
    assert codes == [401] * 6
    hashed = len(hashes)
    locked = client.post("/login", data={"username": "pia", "password": PASSWORD}, follow_redirects=False)
    assert locked.status_code == 429 and "Too many wrong passwords" in locked.text
    assert int(locked.headers["retry-after"]) >= 1 and len(hashes) == hashed, "nothing hashed while locked"
    admin = {"Authorization": f"Bearer {token_for(station.app.state.sessionmaker, 'admin', 'nia')}"}
    listed = {a["name"]: a for a in station.get("/api/accounts", headers=admin).json()}
    assert listed["pia"]["failed_sign_ins"] == 6
    audit = station.get("/api/audit", params={"table": "sign_ins"}, headers=admin).json()
    assert sum(e["new_value"] == "pia" and e["field"] == "refused" for e in audit) == 6
    assert station.post("/api/accounts/pia/unlock", headers=admin).json()["failed_sign_ins"] == 0
    signed = client.post("/login", data={"username": "pia", "password": PASSWORD}, follow_redirects=False)
    assert signed.status_code == 303
