"""Routes that join the study records to the station: run a recorded trial, fit and use a mapping.

The study API (one router per resource: `studies.py`, `subjects.py`, `trials.py` …) keeps the records;
these routes make the station act on them: a trial started there is run here on the control loop (its
samples and result go to that trial), and the calibration captures recorded at full rate are fitted here
into the subject's mapping (Chapter 4), at the report's rate and scored on held-out captures; that
accuracy table is stored with it, and the control loop then uses the mapping.
"""

from __future__ import annotations

import logging
from typing import Any, Literal, cast

import numpy as np
from fastapi import APIRouter, Request
from pydantic import Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.deps import DefinitionDep, FreeSpace, RecordErrorRoute, SessionDep, StrictIn, WhoDep
from app.api.teleop import TeleopDep
from app.auth.deps import Authorized
from app.control.ratelaw import ZeroRegion
from app.db import records
from app.db.blocks import read_samples
from app.db.models import (
    SAMPLE_NEWTON_COLUMNS,
    CalibrationCapture,
    MappingModel,
    Subject,
    Trial,
    session_site,
)
from app.db.records import ConflictError, InvalidError, get_or_404, run_measures
from app.mapping.evaluation import EVALUATION_KINDS, REPORT_RATE_HZ, evaluate_subject
from app.mapping.fit import FitConfig
from app.mapping.model import METHODS, FittedMapping, method_name
from app.mapping.recordings import Recording
from app.mapping.zero import ZeroRegionConfig
from app.teleop import Interface, MappingChoice, RunSpec, Task, TeleopError

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


class RunTrialIn(StrictIn):
    wire_path: str | None = Field(None, description="wire task: path id (the next action names it)")
    start_plate: Literal["a", "b"] = Field("a", description="wire task: the plate the ring starts on")


def active_mapping(db: Session, subject_id: int) -> MappingChoice:
    """The subject's active mapping as the loop takes it: (signal function, name, zero region)."""
    row = db.scalars(select(MappingModel).where(MappingModel.subject_id == subject_id,
                                                MappingModel.active.is_(True))).first()
    if row is None:
        return (None, "statics", None)
    try:
        model = FittedMapping.from_dict(row.model)
        zero = ZeroRegion.from_bands(model.zero)
    except (ValueError, KeyError, TypeError) as exc:
        raise InvalidError(f"stored mapping model {row.id} is unreadable ({exc}); fit a new one") from None
    return (model.apply_one, f"{model.method} (model {row.id})", zero)


@router.post("/trials/{trial_id}/run", tags=["trials"],
             summary="Run a started trial on the control loop; its result finishes the trial",
             dependencies=[FreeSpace])  # 507 below STATION_MIN_FREE_MB
def run_trial(trial_id: int, body: RunTrialIn, db: SessionDep, definition: DefinitionDep,
              teleop: TeleopDep) -> dict:
    """The trial must be running (started with `POST /api/subjects/{id}/trials`). The board and tool are
    set for its task, the subject's active mapping drives the pedal, every tick is recorded to the trial,
    and the task's own scoring ends it: completed or failed with its summary, or interrupted."""
    trial = get_or_404(db, Trial, trial_id)
    if trial.status != "running":
        raise ConflictError(f"trial {trial_id} is {trial.status}; start a new trial to run one")
    if trial.site != session_site(db):  # multi-site: this arm and pedal are this site's subject's
        raise ConflictError(f"trial {trial_id} was started at site {trial.site}; run it at that site's "
                            f"station (this is site {session_site(db)})")
    choice = active_mapping(db, trial.subject_id) if trial.interface == "pedal" else None
    peg = definition.tasks.peg
    practice_s = practice_duration(definition, trial.task) if trial.phase == "practice" else None
    # task and interface: CHECKed in the trials table
    spec = RunSpec(task=cast(Task, trial.task), interface=cast(Interface, trial.interface),
                   kind="practice" if trial.phase == "practice" else "trial",
                   arrangement=trial.arrangement_index or 0, wire_path=body.wire_path,
                   start_plate=body.start_plate, time_limit_s=definition.time_limit_s(trial.task),
                   led_start=peg.led_start, wrong_areas=tuple(peg.wrong_areas), trial_id=trial.id,
                   duration_s=practice_s)
    try:
        started = teleop.start_run(spec, mapping=choice)
    except ValueError as exc:  # the loop's check of the run; a TeleopError is answered 409 app-wide
        raise InvalidError(str(exc)) from None
    records.record_layout(db, trial, arrangement_index=started.get("arrangement"),
                          wire_path=started.get("wire_path"), start_plate=started.get("start_plate"),
                          finish_plate=started.get("finish_plate"), tool=started.get("tool"))
    return {"trial_id": trial.id, "mapping": choice[1] if choice else "buttons", "duration_s": practice_s,
            **started}


def practice_duration(definition: DefinitionDep, task: str) -> float | None:
    """The practice length of the task's block (A3.4: the subject tries the interface), seconds."""
    for _day, ph in definition.phases():
        if getattr(ph, "task", None) == task and getattr(ph, "practice_s", None) is not None:
            return float(ph.practice_s)
    return None


class FitIn(StrictIn):
    method: str = Field("global_ica", description="statics, global_ica, local_ica, knn_cells or knn_forces")
    zero_source: Literal["noise", "rest"] | None = Field(
        None, description="zero-region band from: noise (rest + the other axes' trials, the report's) or rest")
    zero_measure: Literal["minmax", "percentile"] = "minmax"
    zero_margin: float = Field(1.0, gt=0, le=5, description="multiplier on both ends of the band")
    activate: bool = Field(True, description="make it the subject's mapping in use")
    rate_hz: float | None = Field(REPORT_RATE_HZ, gt=0, le=1000, description=(
        "fit and score at this rate, decimated from the recorded captures; default the study definition's "
        "fit_mapping.rate_hz (the report's 50 Hz); null: at the recorded rate"))
    seed: int = 0


def capture_recording(db: Session, subject: Subject) -> Recording:
    """The subject's completed pedal captures as a labelled recording (tared N), oldest first."""
    caps = db.scalars(select(CalibrationCapture).where(
        CalibrationCapture.subject_id == subject.id, CalibrationCapture.interface == "pedal",
        CalibrationCapture.status == "completed").order_by(CalibrationCapture.id)).all()
    parts = []
    for cap in caps:
        samples = read_samples(db, capture_id=cap.id)
        if not len(samples):
            continue
        n = len(samples)
        forces = np.column_stack([samples[c] for c in SAMPLE_NEWTON_COLUMNS])
        parts.append(Recording(subject=np.full(n, subject.code, dtype=object),
                               direction=np.full(n, cap.direction.upper(), dtype=object),
                               rep=np.full(n, cap.repetition, dtype=int),
                               t=(samples["t_ns"] - samples["t_ns"][0]) / 1e9, forces=forces))
    if not parts:
        raise ConflictError(f"subject {subject.code} has no completed pedal captures with samples yet")
    return Recording.concat(parts)


@router.post("/subjects/{subject_id}/mapping/fit", status_code=201, tags=["calibration"],
             summary="Fit the subject's mapping from their captures and store it with its held-out accuracy")
def fit_subject_mapping(subject_id: int, body: FitIn, db: SessionDep, definition: DefinitionDep,
                        teleop: TeleopDep, who: WhoDep) -> dict:
    """Fitted and scored at `rate_hz` (the captures stay recorded at full rate). The accuracy stored is
    held out (leave-one-repetition-out) and, when diagonals were captured, the diagonal test; the score on
    the training data is stored too, labelled `training` (app/mapping/evaluation.py)."""
    subject = get_or_404(db, Subject, subject_id)
    method = method_name(body.method)  # the old hyphenated spelling is still taken
    if method is None:
        raise InvalidError(f"unknown method {body.method!r}; one of {', '.join(METHODS)}")
    rec = capture_recording(db, subject)
    cfg = FitConfig(seed=body.seed, zero=ZeroRegionConfig(source=body.zero_source or "noise",
                                                          measure=body.zero_measure, margin=body.zero_margin))
    rate_hz = body.rate_hz
    phase = definition.fit_phase()
    if "rate_hz" not in body.model_fields_set and phase is not None:
        rate_hz = phase.rate_hz  # not given: the study definition's stated rate
    try:
        ev = evaluate_subject(rec, method, config=cfg, rate_hz=rate_hz)
    except ValueError as exc:
        raise InvalidError(f"cannot fit {method}: {exc}") from None
    accuracy: list[dict[str, Any]] = []
    undefined: dict[str, list[str]] = {}
    for kind in EVALUATION_KINDS:
        table = ev.tables.get(kind)
        if table is None:
            continue
        for d in table.directions:
            pc, pt = table.counts.get((subject.code, d), (0, 0))
            if pt == 0:  # no non-zero command left after the zero regions: undefined, never 0 % (SPEC §6)
                undefined.setdefault(kind, []).append(d)
                continue
            accuracy.append({"evaluation": kind, "direction": d, "n_samples": pt, "n_correct": pc,
                             "accuracy": pc / pt})
    row = records.store_mapping_model(
        db, subject_id=subject.id, method=method, model=ev.model.to_dict(), accuracy=accuracy,
        active=body.activate, who=who, rate_hz=ev.rate_hz,
        reason="fitted by the station from the subject's captures", active_reason="fitted with activate: true")
    in_use = False
    if body.activate:
        try:
            fn, name, zero = active_mapping(db, subject.id)
            teleop.set_mapping(fn, name=name, zero=zero)
            in_use = True
        except TeleopError as exc:  # a run is going on: the new model applies from the next run
            log.info("mapping %s stored, not applied now: %s", row.id, exc)
    return {"model_id": row.id, "method": method, "active": row.active, "in_use_now": in_use,
            "rate_hz": ev.rate_hz, "recorded_rate_hz": ev.recorded_rate_hz, "held_out_folds": ev.folds,
            # the report's figure: held out when there is one, never the training score
            "total_accuracy": ev.total("held_out"),
            "totals": {kind: ev.total(kind) for kind in ev.tables}, "notes": ev.notes,
            "undefined_directions": undefined,
            "accuracy": [{"evaluation": a.evaluation, "direction": a.direction, "n_correct": a.n_correct,
                          "n_samples": a.n_samples, "accuracy": a.accuracy} for a in row.accuracy]}


def stop_run_of_trial(request: Request, trial_id: int, reason: str, *,
                      who: str = "experimenter") -> records.RunMeasures | None:
    """When the study API ends a trial that the loop is running, the run stops with it and its measures
    come back (``RunMeasures``, or None when no run was going): the route writes them into the trial
    with its own outcome, so nothing the run measured is lost (the run's on_finish writes nothing)."""
    station = getattr(request.app.state, "station", None)
    teleop = getattr(station, "teleop", None)
    if teleop is None:
        return None
    try:
        result = teleop.stop_run(reason, trial_id=trial_id, detach=True, by=who)  # None unless its run
    except Exception as exc:  # the loop refused or is gone: the record is ended all the same
        log.warning("could not stop the run of trial %s: %s", trial_id, exc)
        return None
    return None if result is None else run_measures(result)
