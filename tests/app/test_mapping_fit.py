"""The fit route stores held-out accuracy at the report's rate, labelled, with training accuracy apart.

The captures are a synthetic subject's 1 kHz recording written to the station's own database as the
capture follower writes them (completed captures, one sample row per frame); the route, the fit and the
storage are the station's (one with no device and no arm: nothing here runs on the loop).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.db.blocks import count_samples
from app.db.models import CalibrationCapture, MappingAccuracy, MappingModel
from app.db.recorder import SampleRecord
from app.mapping.directions import DIAGONAL_DIRECTIONS, SINGLE_DIRECTIONS
from app.mapping.recordings import Recording
from app.mapping.synthetic import SyntheticSubject
from app.settings import Settings
from tests.quiet import without_devices


def _store_captures(client, sid: int, rec: Recording) -> None:
    factory = client.app.state.sessionmaker
    t0 = time.monotonic_ns()
    samples = []
    with factory() as s:
        for (_, direction, rep), rows in rec.trials():
            t_ns = t0 + np.round(rec.t[rows] * 1e9).astype(np.int64)
            cap = CalibrationCapture(subject_id=sid, interface="pedal", repetition=int(rep), status="completed",
                                     direction="rest" if direction == "REST" else direction,
                                     started_ns=int(t_ns[0]), ended_ns=int(t_ns[-1]))
            s.add(cap)
            s.flush()
            samples.append((cap.id, t_ns, rec.forces[rows]))
        s.commit()
    recorder = client.app.state.recorder  # written as the station writes them: blocks, by the recorder
    for cap_id, t_ns, forces in samples:
        accepted = recorder.record_samples(SampleRecord(t_ns=int(t), seq=k, newtons=f, capture_id=cap_id)
                                           for k, (t, f) in enumerate(zip(t_ns, forces, strict=True)))
        assert accepted == len(t_ns)
        assert recorder.flush(30)


@pytest.fixture
def station_settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", viser_port=0, **without_devices(), _env_file=None)


@pytest.fixture(scope="module")
def recording() -> Recording:
    subject = SyntheticSubject.from_seed(7, name="S01").with_rate(1000.0)
    singles = subject.record(SINGLE_DIRECTIONS, reps=3, session_seed=1)[0]
    diagonals = subject.record(DIAGONAL_DIRECTIONS[:2], reps=1, session_seed=3)[0]
    return Recording.concat([singles, diagonals.only(list(DIAGONAL_DIRECTIONS[:2]))])


def test_the_fitted_subjects_stored_accuracy_is_held_out_and_comes_with_its_rate(client, recording) -> None:
    study = client.post("/api/studies", json={"name": f"fit test {time.monotonic_ns()}"}).json()
    sid = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "S01", "sex": "female"}).json()["id"]
    _store_captures(client, sid, recording)

    r = client.post(f"/api/subjects/{sid}/mapping/fit", json={"method": "global_ica"})
    assert r.status_code == 201, r.text
    fit = r.json()
    assert fit["rate_hz"] == 50.0 and fit["recorded_rate_hz"] == pytest.approx(1000.0, rel=1e-3)
    assert fit["held_out_folds"] == 3
    assert set(fit["totals"]) == {"held_out", "diagonal_test", "training"}
    assert fit["total_accuracy"] == fit["totals"]["held_out"], "the figure shown is the held-out one"
    assert fit["totals"]["training"] == pytest.approx(1.0, abs=0.01)
    assert fit["total_accuracy"] < fit["totals"]["training"]
    assert fit["method"] == "global_ica", "one name for one method: the study definition's"

    with client.app.state.sessionmaker() as s:
        model = s.get(MappingModel, fit["model_id"])
        assert model.rate_hz == 50.0 and model.model["training"]["rate_hz"] == 50.0
        assert model.method == model.model["method"] == "global_ica"
        kinds = {(a.evaluation, a.direction) for a in s.query(MappingAccuracy).filter_by(model_id=model.id)}
        assert {("held_out", d) for d in SINGLE_DIRECTIONS} <= kinds
        assert {("diagonal_test", d) for d in DIAGONAL_DIRECTIONS[:2]} <= kinds
        assert {("training", d) for d in SINGLE_DIRECTIONS} <= kinds
        # the 1 kHz capture stays as recorded: the fit decimated a copy
        n = sum(count_samples(s, capture_id=c.id) for c in s.query(CalibrationCapture).filter_by(subject_id=sid))
        assert n == len(recording)
    listed = client.get(f"/api/subjects/{sid}/mapping-models").json()[-1]
    assert listed["rate_hz"] == 50.0
    assert {a["evaluation"] for a in listed["accuracy"]} == {"held_out", "diagonal_test", "training"}

    full = client.post(f"/api/subjects/{sid}/mapping/fit", json={"method": "statics", "rate_hz": None,
                                                                 "activate": False}).json()
    assert full["rate_hz"] is None and full["held_out_folds"] == 3
    bad = client.post(f"/api/subjects/{sid}/mapping/fit", json={"method": "statics", "rate_hz": 0})
    assert bad.status_code == 422
