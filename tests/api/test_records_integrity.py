"""Issue #8 over the study API: bad records refused with a 4xx that says what is allowed, nothing
silently changed, no 5xx from out-of-range numbers or broken text, every change audited.

Each test reproduces one finding of the issue (numbers from the tiny study definition, experiments/tiny.json).
"""

from __future__ import annotations

import csv
import io

import pytest
from sqlalchemy import text

from tests.signin import sign_in


@pytest.fixture
def subject(client) -> dict:
    study = client.post("/api/studies", json={"name": "integrity"}).json()
    response = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "I01", "sex": "female"})
    assert response.status_code == 201, response.text
    return response.json()


@pytest.fixture
def running(client, subject) -> dict:
    client.post(f"/api/subjects/{subject['id']}/sessions", json={"day": 2})
    trial = client.post(f"/api/subjects/{subject['id']}/trials",
                        json={"task": "peg", "interface": "pedal", "phase": "task"})
    assert trial.status_code == 201, trial.text
    return trial.json()


# -- finding 6: bad records are refused, checked against the loaded study definition ---------------------
@pytest.mark.parametrize(("interface", "direction", "repetition", "says"), [
    ("pedal", "UP", 1, "allowed: rest, F, B"),  # not a direction of the pedal's calibration
    ("pedal", "F", 7, "asks for 1"),  # tiny.json: single directions once
    ("buttons", "F", 1, "allowed: round"),  # the button box has rounds, not directions
    ("pedal", "round", 1, "allowed: rest"),  # rounds are the button box's
    ("buttons", "round", 2, "asks for 1"),  # tiny.json: one habituation round
])
def test_a_capture_outside_the_definition_is_refused(client, subject, interface, direction, repetition,
                                                     says) -> None:
    r = client.post(f"/api/subjects/{subject['id']}/captures",
                    json={"interface": interface, "direction": direction, "repetition": repetition})
    assert r.status_code == 422, r.text
    assert says in r.json()["detail"]
    assert client.get(f"/api/subjects/{subject['id']}/captures").json() == []


def test_the_captures_the_definition_asks_for_are_accepted(client, subject) -> None:
    for interface, direction in (("pedal", "rest"), ("pedal", "F"), ("pedal", "LF"), ("buttons", "round")):
        r = client.post(f"/api/subjects/{subject['id']}/captures",
                        json={"interface": interface, "direction": direction, "repetition": 1})
        assert r.status_code == 201, r.text
        client.post(f"/api/captures/{r.json()['id']}/finish", json={"status": "completed"})


def test_a_day_outside_the_study_is_refused(client, subject) -> None:
    r = client.post(f"/api/subjects/{subject['id']}/trials",
                    json={"task": "peg", "interface": "pedal", "phase": "task", "day": 7})
    assert r.status_code == 422 and "1, 2, 3, 4" in r.json()["detail"]
    s = client.post(f"/api/subjects/{subject['id']}/sessions", json={"day": 5})
    assert s.status_code == 422 and "day 5" in s.json()["detail"]
    arrangement = client.post(f"/api/subjects/{subject['id']}/trials",
                              json={"task": "peg", "interface": "pedal", "phase": "task", "arrangement_index": 2})
    assert arrangement.status_code == 422 and "2 peg arrangements" in arrangement.json()["detail"]


def test_a_completion_time_longer_than_the_trial_ran_is_refused(client, running) -> None:
    r = client.post(f"/api/trials/{running['id']}/finish", json={"outcome": "completed", "completion_time_s": 41.2})
    assert r.status_code == 422 and "longer than trial" in r.json()["detail"]
    assert client.get(f"/api/trials/{running['id']}").json()["status"] == "running", "nothing was stored"
    # 1 ms: less than the two requests above have taken since the trial started
    ok = client.post(f"/api/trials/{running['id']}/finish", json={"outcome": "completed", "completion_time_s": 0.001})
    assert ok.status_code == 200, ok.text
    patch = client.patch(f"/api/trials/{running['id']}", json={"completion_time_s": 41.2, "reason": "typed it"})
    assert patch.status_code == 422


@pytest.mark.parametrize("kind", ["eye_check_start", "wrong_movement"])
def test_a_trial_measure_without_a_running_trial_is_refused(client, subject, kind) -> None:
    r = client.post("/api/events", json={"type": kind, "source": "observer", "subject_id": subject["id"]})
    assert r.status_code == 409 and "needs a running trial" in r.json()["detail"]
    assert client.get("/api/events", params={"subject_id": subject["id"]}).json() == []
    note = client.post("/api/events", json={"type": "note", "text": "subject arrived", "subject_id": subject["id"]})
    assert note.status_code == 201, "a note needs no trial"


@pytest.mark.both_backends  # column types, text and constraints differ by backend
def test_an_idempotency_key_reused_with_different_text_is_a_conflict(client, running) -> None:
    first = client.post("/api/events", json={"type": "note", "text": "first", "idempotency_key": "k1"})
    assert first.status_code == 201
    retry = client.post("/api/events", json={"type": "note", "text": "first", "idempotency_key": "k1"})
    assert retry.status_code == 200 and retry.json()["id"] == first.json()["id"]
    other = client.post("/api/events", json={"type": "note", "text": "second", "idempotency_key": "k1"})
    assert other.status_code == 409 and "different content" in other.json()["detail"]


@pytest.mark.parametrize(("path", "body"), [
    ("/api/studies", {"name": "x", "sed": 3}),
    ("/api/events", {"type": "note", "text": "t", "trail_id": 1}),
])
def test_unknown_json_keys_are_refused(client, path, body) -> None:
    r = client.post(path, json=body)
    assert r.status_code == 422
    assert any(e["type"] == "extra_forbidden" for e in r.json()["detail"])


# -- finding 7: NaN / Infinity are refused wherever they appear ---------------------------------------------
@pytest.mark.both_backends  # column types, text and constraints differ by backend
@pytest.mark.parametrize("raw", [
    '{"method": "statics", "model": {"w": [1.0, NaN]}, "accuracy": []}',
    '{"method": "statics", "model": {}, "accuracy": [{"direction": "F", "n_samples": 2, "n_correct": 1, '
    '"mean_error_rad": NaN}]}',
    '{"method": "statics", "model": {"w": Infinity}, "accuracy": []}',
])
def test_nan_or_infinity_in_a_body_is_refused_and_nothing_is_stored(client, subject, raw) -> None:
    r = client.post(f"/api/subjects/{subject['id']}/mapping-models", content=raw,
                    headers={"content-type": "application/json"})
    assert r.status_code == 422 and "finite number" in r.json()["detail"]
    assert client.get(f"/api/subjects/{subject['id']}/mapping-models").json() == []


def test_the_422_answer_itself_survives_a_nan_in_a_typed_field(client, running) -> None:
    r = client.post(f"/api/trials/{running['id']}/finish", content='{"outcome": NaN}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422


# -- finding 8: no 5xx from huge integers or broken text ---------------------------------------------------------
@pytest.mark.both_backends  # column types, text and constraints differ by backend
@pytest.mark.parametrize(("method", "path", "body"), [
    ("get", "/api/subjects/9223372036854775808", None),
    ("get", "/api/trials/2147483648", None),  # over 32 bits: PostgreSQL's INTEGER
    ("get", "/api/events?trial_id=9223372036854775808", None),
    ("get", "/api/audit?offset=9223372036854775808", None),
    ("post", "/api/studies", {"name": "big", "seed": 9223372036854775808}),
    ("post", "/api/studies", {"name": "big", "seed": 2147483648}),
])
def test_integers_beyond_the_columns_are_a_422(client, admin_client, subject, method, path, body) -> None:
    who = admin_client if path.startswith("/api/audit") else client  # the rights come first (403)
    r = who.request(method, path, json=body)
    assert r.status_code == 422, (r.status_code, r.text)


@pytest.mark.both_backends  # column types, text and constraints differ by backend
def test_out_of_range_integers_in_trial_fields_are_a_422(client, subject, running) -> None:
    for field, value in (("index", 2**63), ("day", 2**40), ("arrangement_index", 2**31)):
        r = client.post(f"/api/subjects/{subject['id']}/trials",
                        json={"task": "wire", "interface": "pedal", "phase": "task", field: value})
        assert r.status_code == 422, (field, r.text)
    r = client.post(f"/api/trials/{running['id']}/finish", json={"outcome": "failed", "collisions_count": 2**63})
    assert r.status_code == 422


@pytest.mark.both_backends  # column types, text and constraints differ by backend
@pytest.mark.parametrize("raw", ['{"type": "note", "text": "\\ud800"}', '{"type": "note", "text": "a\\u0000b"}'])
def test_a_lone_surrogate_or_nul_in_text_is_a_422(client, running, raw) -> None:
    r = client.post("/api/events", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and ("surrogate" in r.json()["detail"] or "NUL" in r.json()["detail"])


# -- finding 9: every change audited, through one function per change ----------------------------------------------
def test_activating_a_model_audits_both_the_old_and_the_new_and_who_asked(client, admin_client, subject) -> None:
    sid = subject["id"]
    # who asked: the signed-in account (tests/signin.py gives the client alice's, then bob's token)
    first = sign_in(client, "experimenter", "alice").post(f"/api/subjects/{sid}/mapping-models",
                                                          json={"method": "statics", "model": {}}).json()
    second = client.post(f"/api/subjects/{sid}/mapping-models",
                         json={"method": "statics", "model": {}, "active": False}).json()
    sign_in(client, "experimenter", "bob").post(f"/api/mapping-models/{second['id']}/activate")
    entries = [e for e in admin_client.get("/api/audit", params={"table": "mapping_models"}).json() if e["field"] == "active"]
    assert [(e["row_id"], e["who"], e["old_value"], e["new_value"]) for e in entries] == [
        (first["id"], "alice", "False", "True"),
        (first["id"], "bob", "True", "False"),
        (second["id"], "bob", "False", "True"),
    ]


def test_breaks_skips_and_events_are_audited_with_who(client, admin_client, subject, running) -> None:
    sign_in(client, "experimenter", "carol").post("/api/events", json={"type": "wrong_movement"})
    client.post(f"/api/trials/{running['id']}/finish", json={"outcome": "completed"})
    b = sign_in(client, "experimenter", "dave").post(f"/api/subjects/{subject['id']}/breaks", json={
        "task": "peg", "interface": "pedal", "phase": "task", "after_successes": 1}).json()
    client.post(f"/api/breaks/{b['id']}/end")
    sign_in(client, "experimenter", "erin").post(f"/api/subjects/{subject['id']}/diagonals/skip",
                                                 json={"reason": "tired"})
    audit = admin_client.get("/api/audit").json()
    seen = {(e["table_name"], e["action"], e["field"], e["who"]) for e in audit}
    assert ("events", "create", None, "carol") in seen
    assert ("breaks", "create", None, "dave") in seen and ("breaks", "update", "ended_at", "dave") in seen
    assert ("events", "create", None, "erin") in seen


# -- finding 11: acknowledged means durable -------------------------------------------------------------------------
@pytest.mark.both_backends  # column types, text and constraints differ by backend
def test_commits_are_fully_durable_on_both_backends(db_url, engine) -> None:
    from sqlalchemy import create_engine

    from app.db.session import make_engine

    if engine.dialect.name == "sqlite":
        with engine.connect() as c:
            assert c.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
        return
    # a server whose database defaults to asynchronous commits: the station's connections still wait
    database = engine.url.database
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
        c.execute(text(f'ALTER DATABASE "{database}" SET synchronous_commit = off'))
    plain = create_engine(engine.url)
    station = make_engine(db_url)
    try:
        with plain.connect() as c:
            assert c.execute(text("SHOW synchronous_commit")).scalar() == "off"
        with station.connect() as c:
            assert c.execute(text("SHOW synchronous_commit")).scalar() == "on"
            c.rollback()
            assert c.execute(text("SHOW synchronous_commit")).scalar() == "on", "kept past a rollback"
    finally:
        plain.dispose()
        station.dispose()


# -- finding 12: the export describes every column and reproduces its numbers --------------------------------------
def _csv(client, name: str) -> list[dict]:
    r = client.get(f"/api/export/{name}.csv")
    assert r.status_code == 200, r.text
    return list(csv.DictReader(io.StringIO(r.text)))


def test_studies_are_exported_and_every_column_is_in_the_codebook(admin_client, subject) -> None:
    client = admin_client  # the admin exports
    studies = _csv(client, "studies")
    assert [s["id"] for s in studies] == [str(subject["study_id"])]
    codebook = _csv(client, "codebook")
    described = {(row["file"], row["column"]) for row in codebook}
    for name in client.get("/api/export").json()["files"]:
        file = name.rsplit("/", 1)[1]
        header = client.get(name).text.splitlines()[0].split(",")
        for column in header:
            assert (file, column) in described, (file, column)
    meaning = {(r["file"], r["column"]): r["meaning"] for r in codebook}
    assert "samples.t_ns" not in meaning[("samples.csv", "t_ns")], "t_ns is described, not referred to itself"
    assert "button box" in meaning[("samples.csv", "seq")]
    for kind in ("wrong_hit", "collision", "run_result", "wrong_movement"):
        assert ("events.csv", f"payload[{kind}]") in described


# -- finding 13: durations as people say them; a break with no body is the one next-action says is due ------------
@pytest.mark.parametrize(("seconds", "said"), [(5, "5 s"), (180, "3 min"), (300, "5 min"), (90, "1 min 30 s"),
                                               (3900, "1 h 5 min"), (0.5, "0.5 s")])
def test_durations_read_as_people_say_them(seconds, said) -> None:
    from app.study.engine import say_duration

    assert say_duration(seconds) == said



def test_a_break_with_no_body_starts_the_due_break(client, subject) -> None:
    from tests.api.test_protocol_api import Console

    sid = subject["id"]
    assert client.post(f"/api/subjects/{sid}/breaks").status_code == 409  # nothing due yet
    console = Console(client, sid)
    practice_text = None
    for _ in range(200):
        action = console.next()
        if action["kind"] == "break":
            break
        if action["kind"] == "practice":
            practice_text = action["instruction"]
        console.do(action)
    assert action["kind"] == "break"
    # durations as people say them (tiny.json: practice 5 s, break 3 s), never "0.0833333 min"
    assert practice_text is not None and "for 5 s." in practice_text
    assert f"Break of {action['duration_s']:g} s" in action["instruction"]
    after = int(action["reason"].split("_")[1])  # after_<n>_successes
    trials = "trial" if after == 1 else "trials"  # "after 1 successful peg trials" read wrong
    assert f" after {after} successful {action['task']} {trials} (" in action["instruction"], action["instruction"]
    r = client.post(f"/api/subjects/{sid}/breaks")
    assert r.status_code == 201, r.text
    b = r.json()
    assert (b["task"], b["interface"], b["phase"], b["duration_s"]) == (
        action["task"], action["interface"], action["phase"], action["duration_s"])
    assert client.post(f"/api/subjects/{sid}/breaks").status_code == 409  # already running
