"""Events from people: server clock, attached to the running trial, a retried post never duplicates."""

from __future__ import annotations

import pytest


@pytest.fixture
def running(client) -> dict:
    study = client.post("/api/studies", json={"name": "events"}).json()
    subject = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "E01", "sex": "male"}).json()
    client.post(f"/api/subjects/{subject['id']}/sessions", json={"day": 2})
    trial = client.post(f"/api/subjects/{subject['id']}/trials",
                        json={"task": "peg", "interface": "pedal", "phase": "task"})
    assert trial.status_code == 201, trial.text
    return trial.json()


def test_a_retried_post_returns_the_first_event(client, running) -> None:
    body = {"type": "wrong_movement", "source": "experimenter", "idempotency_key": "tablet-7:42"}
    first = client.post("/api/events", json=body)
    again = client.post("/api/events", json=body)
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json() == again.json()
    # The same key in the header works too.
    header = client.post("/api/events", json={"type": "wrong_movement"}, headers={"Idempotency-Key": "tablet-7:42"})
    assert header.status_code == 200 and header.json()["id"] == first.json()["id"]
    events = client.get("/api/events", params={"trial_id": running["id"], "type": "wrong_movement"}).json()
    assert len(events) == 1
    assert client.get(f"/api/trials/{running['id']}").json()["wrong_movements"] == 1


def test_a_key_reused_for_another_kind_of_event_is_a_conflict(client, running) -> None:
    assert client.post("/api/events", json={"type": "eye_check_start", "source": "observer",
                                            "idempotency_key": "k1"}).status_code == 201
    response = client.post("/api/events", json={"type": "wrong_movement", "idempotency_key": "k1"})
    assert response.status_code == 409
    assert "k1" in response.json()["detail"]


def test_events_go_to_the_only_running_trial_on_the_server_clock(client, running) -> None:
    start = client.post("/api/events", json={"type": "eye_check_start", "source": "observer"}).json()
    stop = client.post("/api/events", json={"type": "eye_check_stop", "source": "observer"}).json()
    assert start["trial_id"] == stop["trial_id"] == running["id"]
    assert start["subject_id"] == running["subject_id"]
    assert running["started_ns"] < start["t_ns"] < stop["t_ns"]
    trial = client.get(f"/api/trials/{running['id']}").json()
    assert trial["eye_checks_count"] == 1
    assert trial["eye_checks_duration_s"] == pytest.approx((stop["t_ns"] - start["t_ns"]) / 1e9)


def test_an_eye_check_open_at_the_end_is_closed_by_the_end(client, running) -> None:
    start = client.post("/api/events", json={"type": "eye_check_start", "source": "observer"}).json()
    client.post("/api/events", json={"type": "eye_check_start", "source": "observer"})  # pressed twice: one look
    done = client.post(f"/api/trials/{running['id']}/finish", json={"outcome": "completed",
                                                                   "completion_time_s": 0.001}).json()
    assert done["eye_checks_count"] == 1
    assert done["eye_checks_duration_s"] == pytest.approx((done["ended_ns"] - start["t_ns"]) / 1e9)


def test_notes_need_text_and_keep_it(client, running) -> None:
    assert client.post("/api/events", json={"type": "note"}).status_code == 422
    note = client.post("/api/events", json={"type": "note", "text": "=cmd|' /C calc'!A0"}).json()
    assert note["payload"] == {"text": "=cmd|' /C calc'!A0"}  # stored as given; the export neutralises it


@pytest.mark.parametrize("body", [
    {"type": "kick"},
    {"type": "note", "text": "x", "source": "robot"},
    {"type": "wrong_movement", "idempotency_key": ""},
])
def test_bad_events_are_422(client, running, body) -> None:
    response = client.post("/api/events", json=body)
    assert response.status_code == 422
    assert response.json()["detail"]


def test_unknown_trial_or_subject_is_404(client, running) -> None:
    response = client.post("/api/events", json={"type": "wrong_movement", "trial_id": 99999})
    assert response.status_code == 404 and "99999" in response.json()["detail"]
    assert client.post("/api/events", json={"type": "wrong_movement", "subject_id": 99999}).status_code == 404
