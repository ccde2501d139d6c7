"""A simulated study: virtual subjects with known skill, learning and interface effect, recorded through the
station's records and recorder, exported as all.zip and analysed; the analysis must recover the truth.

Why simulate performance instead of running the closed-loop demo operator (app/demo.py, `python -m app demo`) trial by
trial: that operator drives the real-time station (device processes, 1 kHz loop, pybullet) and a trial
takes its real length, 10-60 s; a study of tiny.json is 16 trials a subject, minutes each subject, and the
demo operator has no notion of skill or learning. So each trial here is generated from the subject's
parameters: its completion time from the power law of practice, its tool path as minimum-jerk reaches
(buttons: broken into taps with pauses, as the operator's sigma-delta presses are), its events (wrong
movements, collisions, eye checks) from per-interface rates. Everything else is the station's own path:
the study definition's plan (app.study.engine.subject_plan) and counterbalancing (assign_group), trials
started and finished by app.db.records, events by create_event, samples through the Recorder into blocks,
a migrated SQLite file, the export's all.zip. The analysis then sees nothing but that zip.

Time: the samples and events carry a simulated clock, the trial's start on the station's clock plus the
simulated time into the trial; after a trial is finished its end is set to start + simulated length, so
the trials table agrees with its samples.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select

from app.control.buttons import BACKWARD, DOWN, FORWARD, LEFT, RIGHT, UP
from app.db import records
from app.db.export import iter_zip
from app.db.migrate import upgrade_to_head
from app.db.models import (
    MappingAccuracy,
    MappingModel,
    QuestionnaireAnswer,
    Schedule,
    Study,
    StudySession,
    Subject,
    Trial,
    audit,
)
from app.db.recorder import Recorder, SampleRecord
from app.db.session import make_engine, make_sessionmaker
from app.mapping.directions import DIAGONAL_DIRECTIONS, SINGLE_DIRECTIONS
from app.mapping.report import REPORT_NUMBERS
from app.study.definition import TaskBlockPhase, load_study
from app.study.engine import subject_plan
from app.study.schedule import assign_group

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DEFINITION = REPO / "experiments" / "tiny.json"
WHO = "simulation"


@dataclass(frozen=True)
class SimulationConfig:
    """The truth put into the simulated study; each default says where it comes from."""

    subjects: int = 8
    seed: int = 20180703
    pedal_time_ratio: float = 0.7
    """Pedal completion time / buttons completion time: the follow-up work's "about 30 % faster"."""
    ratio_sd: float = 0.05
    """Per-subject spread of log(ratio) around log(pedal_time_ratio)."""
    learning_rate: float = 0.3
    """Mean exponent b of T = a·N^-b (Newell & Rosenbloom 1981 report b of 0.2-0.6 across tasks)."""
    learning_rate_sd: float = 0.04
    """Per-subject spread of b."""
    first_trial_s: tuple[tuple[str, float], ...] = (("peg", 40.0), ("wire", 30.0))
    """Buttons' first-trial time per task for an average subject (the demo operator takes 20-40 s)."""
    skill_sd: float = 0.2
    """Per-subject spread of log(first-trial time): some people are faster."""
    noise_sd: float = 0.1
    """Trial-to-trial spread of log(time)."""
    fail_probability: float = 0.1
    """A trial fails (peg: a wrong hit) and is repeated; failed trials are recorded, not learned from."""
    taps_per_reach: tuple[tuple[str, int], ...] = (("pedal", 1), ("buttons", 3))
    """Submovements per reach: the pedal's rate control is one continuous push, the buttons' taps are
    several (the smoothness measures must see this)."""
    pause_s: float = 0.25
    """Pause between the buttons' taps within one reach."""
    reaches: int = 6
    """Reaches per trial (peg: between buttons; wire: along the wire's path)."""
    fs_hz: float = 50.0
    """Samples per simulated second. The station ticks at 1 kHz; 50 Hz keeps a 16-trial subject at some
    15 000 samples (the recorder's CPU time is most of a simulated subject's) and is still 5 times the
    smoothness measures' 10 Hz band (they resample to 100 Hz)."""
    wrong_movement_rate: tuple[tuple[str, float], ...] = (("pedal", 0.5), ("buttons", 1.0))
    """Conductor-counted wrong movements per trial, Poisson mean."""
    collision_rate: tuple[tuple[str, float], ...] = (("pedal", 1.0), ("buttons", 2.0))
    """Wire: ring-wire contacts per trial, Poisson mean; each 0.2-1 s."""
    eye_check_rate: float = 1.0
    """Looks at the foot per trial, Poisson mean; each 0.5-2 s."""


@dataclass(frozen=True)
class SubjectTruth:
    code: str
    first_trial_factor: float
    learning_rate: float
    log_ratio: float


@dataclass(frozen=True)
class Truth:
    config: SimulationConfig
    subjects: tuple[SubjectTruth, ...]

    def to_json(self) -> dict[str, Any]:
        return {"config": dataclasses.asdict(self.config), "subjects": [dataclasses.asdict(s) for s in self.subjects],
                "true_pedal_time_ratio": self.config.pedal_time_ratio,
                "true_learning_rate": self.config.learning_rate,
                "mean_subject_learning_rate": float(np.mean([s.learning_rate for s in self.subjects])),
                "mean_subject_log_ratio": float(np.mean([s.log_ratio for s in self.subjects]))}


def draw_subjects(config: SimulationConfig) -> Truth:
    rng = np.random.default_rng(config.seed)
    subjects = tuple(
        SubjectTruth(code=f"V{k + 1:02d}", first_trial_factor=float(np.exp(rng.normal(0.0, config.skill_sd))),
                     learning_rate=float(rng.normal(config.learning_rate, config.learning_rate_sd)),
                     log_ratio=float(rng.normal(math.log(config.pedal_time_ratio), config.ratio_sd)))
        for k in range(config.subjects))
    return Truth(config=config, subjects=subjects)


# ------------------------------------------------------------------------------------------ trajectories


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def trajectory(duration_s: float, *, reaches: int, taps: int, pause_s: float, fs_hz: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t s, positions mm n×3, velocity commands n×4) of a trial of ``duration_s``: ``reaches`` reaches
    between random points of the boards' workspace, each as ``taps`` minimum-jerk pieces with pauses."""
    start = np.array([400.0, 0.0, 300.0])
    points = [start]
    for _ in range(reaches):
        points.append(start + rng.uniform([-60, -60, -30], [60, 60, 30]))
    n = int(round(duration_s * fs_hz)) + 1
    t = np.arange(n) / fs_hz
    pieces = reaches * taps
    pauses = reaches * (taps - 1) * pause_s
    move_s = max(duration_s - pauses, 0.2 * duration_s)
    pause = (duration_s - move_s) / max(reaches * (taps - 1), 1) if taps > 1 else 0.0
    distances = np.array([np.linalg.norm(points[k + 1] - points[k]) for k in range(reaches)])
    piece_s = np.repeat(distances / distances.sum() * move_s / taps, taps)
    pos = np.repeat(points[:1], n, axis=0).astype(float)
    t0 = 0.0
    here = points[0].copy()
    for k in range(pieces):
        reach = k // taps
        step = (points[reach + 1] - points[reach]) / taps
        t1 = t0 + piece_s[k]
        inside = (t >= t0) & (t <= t1)
        pos[inside] = here + np.outer(_min_jerk((t[inside] - t0) / piece_s[k]), step)
        here = here + step
        pos[t > t1] = here
        t0 = t1 + (pause if (k % taps) < taps - 1 else 0.0)
    velocity = np.gradient(pos, 1.0 / fs_hz, axis=0)
    velocity[np.linalg.norm(velocity, axis=1) < 1e-6] = 0.0  # standing still: the command is zero
    command = np.column_stack([velocity, np.zeros(n)])
    return t, pos, command


# -------------------------------------------------------------------------------------------- the study


def _rate(pairs: tuple[tuple[str, float], ...], key: str) -> float:
    return dict(pairs)[key]


def _record_trial(sessions: Any, recorder: Recorder, *, subject: Subject, session_id: int, day: int,
                  task: str, interface: str, phase: str, completion_s: float, success: bool,
                  config: SimulationConfig, rng: np.random.Generator, foot: str) -> None:
    with sessions() as db:
        trial = records.start_trial(db, subject_id=subject.id, task=task, interface=interface, phase=phase,
                                    day=day, session_id=session_id, foot=foot, who=WHO)
        trial_id, t0_ns = trial.id, trial.started_ns
    lead_s = float(rng.uniform(1.0, 3.0))  # from the trial's start to the task clock's start
    duration_s = lead_s + completion_s + 1.0
    taps = int(_rate(config.taps_per_reach, interface))
    t, pos, cmd = trajectory(completion_s, reaches=config.reaches, taps=taps, pause_s=config.pause_s,
                             fs_hz=config.fs_hz, rng=rng)
    # at rest before the task clock starts and for a second after it stops
    lead = np.arange(0.0, lead_s, 1.0 / config.fs_hz)
    tail = np.arange(1, int(config.fs_hz) + 1) / config.fs_hz
    t_all = np.concatenate([lead, lead_s + t, lead_s + t[-1] + tail])
    pos_all = np.vstack([np.repeat(pos[:1], len(lead), 0), pos, np.repeat(pos[-1:], len(tail), 0)])
    cmd_all = np.vstack([np.zeros((len(lead), 4)), cmd, np.zeros((len(tail), 4))])
    samples = [SampleRecord(t_ns=t0_ns + int(round(ts * 1e9)), seq=k, trial_id=trial_id, command=tuple(c),
                            pose=(*p, 0.0),
                            buttons=(_mask(c), 1) if interface == "buttons" else None)
               for k, (ts, p, c) in enumerate(zip(t_all, pos_all, cmd_all, strict=True))]
    recorder.record_samples(samples)
    # the trial's events on the simulated clock
    with sessions() as db:
        def at_ns(s: float) -> int:
            return t0_ns + int(round((lead_s + s) * 1e9))

        for _ in range(rng.poisson(_rate(config.wrong_movement_rate, interface))):
            s = float(rng.uniform(0, completion_s))
            records.create_event(db, type=records.WRONG_MOVEMENT, source="experimenter", t_ns=at_ns(s),
                                 trial_id=trial_id, task_clock_s=s)
        for _ in range(rng.poisson(config.eye_check_rate)):
            s = float(rng.uniform(0, completion_s * 0.8))
            look = float(rng.uniform(0.5, 2.0))
            records.create_event(db, type=records.EYE_CHECK_START, source="observer", t_ns=at_ns(s),
                                 trial_id=trial_id, task_clock_s=s)
            records.create_event(db, type=records.EYE_CHECK_STOP, source="observer", t_ns=at_ns(s + look),
                                 trial_id=trial_id, task_clock_s=s + look)
        collisions, collision_s, hits = None, None, None
        if task == "wire":
            collisions, collision_s = 0, 0.0
            for _ in range(rng.poisson(_rate(config.collision_rate, interface))):
                s, length = float(rng.uniform(0, completion_s * 0.9)), float(rng.uniform(0.2, 1.0))
                records.create_event(db, type=records.COLLISION, source="station", t_ns=at_ns(s), trial_id=trial_id,
                                     task_clock_s=s, payload={"duration_s": length, "end_ns": at_ns(s + length),
                                                              "end_s": s + length, "closed_by_finish": False})
                collisions, collision_s = collisions + 1, collision_s + length
        else:
            hits = 0 if success else 1
            if not success:
                records.create_event(db, type=records.WRONG_HIT, source="station", t_ns=at_ns(completion_s),
                                     trial_id=trial_id, task_clock_s=completion_s,
                                     payload={"kind_of_hit": "side", "body": "peg", "t_s": lead_s + completion_s})
        db.commit()
        trial = db.get(Trial, trial_id)
        ended_ns = t0_ns + int(round(duration_s * 1e9))
        measures = records.RunMeasures(
            status="completed", ended_ns=ended_ns, sim_wrong_hits=hits, collisions_count=collisions,
            collisions_duration_s=collision_s, completion_time_s=completion_s if success else None,
            payload={"status": "completed", "run_kind": "trial", "simulated": True})
        records.finish_trial(db, trial, outcome="completed" if success else "failed", completion_time_s=None,
                             measures=measures, who=WHO)
        # the simulated clock: the trial ends its simulated length after it started
        trial.ended_ns = ended_ns
        trial.ended_at = trial.started_at + dt.timedelta(seconds=duration_s)
        records.refresh_trial_summary(db, trial)
        db.commit()


def _mask(command: np.ndarray) -> int:
    """The buttons held for a command (SPEC §5 bits via app.control.buttons), 0 at rest."""
    mask = 0
    for value, (plus, minus) in zip(command[:3], ((RIGHT, LEFT), (FORWARD, BACKWARD), (UP, DOWN)), strict=True):
        if value > 0:
            mask |= plus
        elif value < 0:
            mask |= minus
    return mask


def _questionnaire(db: Any, subject: Subject, rng: np.random.Generator) -> None:
    # pedal rated one point more intuitive / easy / accurate (Q1-Q3), less tiring (Q5-Q6) than buttons
    for interface, shift in (("pedal", 1), ("buttons", 0)):
        scores = {"q1": 3 + shift, "q2": 3 + shift, "q3": 3 + shift, "q4": 2 - shift, "q5": 2, "q6": 2 - shift}
        scores = {k: int(np.clip(v + rng.integers(-1, 2), 1, 5 if k in ("q1", "q2", "q3") else 3))
                  for k, v in scores.items()}
        row = QuestionnaireAnswer(subject_id=subject.id, interface=interface, q4_text=None, **scores)
        db.add(row)
        db.flush()
        audit(db, who=WHO, action="create", table_name="questionnaire_answers", row_id=row.id, new_value=interface)


def _mapping(db: Any, subject: Subject, rng: np.random.Generator) -> None:
    """A statics model with accuracies drawn around the report's statics figures (Fig. 32)."""
    model = MappingModel(subject_id=subject.id, method="statics", model={"simulated": True}, active=True,
                         rate_hz=50.0)
    db.add(model)
    db.flush()
    audit(db, who=WHO, action="create", table_name="mapping_models", row_id=model.id, new_value="statics")
    for dset, directions, evaluation in (("single", SINGLE_DIRECTIONS, "held_out"),
                                         ("diagonal", DIAGONAL_DIRECTIONS, "diagonal_test")):
        mean = REPORT_NUMBERS[("statics", dset)]["total"]
        for direction in directions:
            n = 500
            p = float(np.clip(rng.normal(REPORT_NUMBERS[("statics", dset)].get(direction, mean), 0.08), 0, 1))
            correct = int(rng.binomial(n, p))
            db.add(MappingAccuracy(model_id=model.id, evaluation=evaluation, direction=direction, n_samples=n,
                                   n_correct=correct, accuracy=correct / n))


def run_study(database_url: str, *, config: SimulationConfig, definition_path: Path = DEFAULT_DEFINITION
              ) -> Truth:
    """Record the simulated study into the (empty) database at ``database_url``; returns the truth."""
    definition = load_study(definition_path)
    truth = draw_subjects(config)
    upgrade_to_head(database_url)
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    rng = np.random.default_rng(config.seed + 1)
    first = dict(config.first_trial_s)
    interfaces = [definition.interface_by_number(1).key, definition.interface_by_number(2).key]
    try:
        with sessions() as db:
            study = Study(name=f"simulated-{config.seed}-{config.subjects}", definition_name=definition.name,
                          definition=definition.model_dump(mode="json"), seed=definition.counterbalance.seed)
            db.add(study)
            db.flush()
            audit(db, who=WHO, action="create", table_name="studies", row_id=study.id, new_value=study.name)
            db.commit()
            study_id, study_seed = study.id, study.seed
        with Recorder(sessions) as recorder:
            for index, person in enumerate(truth.subjects):
                with sessions() as db:
                    groups = db.scalars(select(Schedule.counterbalance_group).join(Subject)
                                        .where(Subject.study_id == study_id).order_by(Schedule.subject_index)).all()
                    assignment = assign_group(groups, seed=study_seed, subject_index=index, interfaces=interfaces)
                    subject = Subject(study_id=study_id, code=person.code, sex="undisclosed", age=None,
                                      dominant_leg="right")
                    db.add(subject)
                    db.flush()
                    db.add(Schedule(subject_id=subject.id, counterbalance_group=assignment.group,
                                    first_interface=assignment.interface_order[0],
                                    interface_order=",".join(assignment.interface_order), seed=assignment.seed,
                                    subject_index=assignment.subject_index, tie_broken=assignment.tie_broken))
                    audit(db, who=WHO, action="create", table_name="subjects", row_id=subject.id,
                          new_value=subject.code)
                    _mapping(db, subject, rng)
                    db.commit()
                    db.refresh(subject)
                    db.expunge(subject)
                completed: dict[tuple[str, str], int] = {}
                for step in subject_plan(definition, assignment.interface_order):
                    if step.kind == "questionnaire":
                        with sessions() as db:
                            if not db.scalars(select(QuestionnaireAnswer)
                                              .where(QuestionnaireAnswer.subject_id == subject.id)).first():
                                _questionnaire(db, subject, rng)
                                db.commit()
                        continue
                    if step.kind != "task_block" or not isinstance(step.definition_ref, TaskBlockPhase):
                        continue
                    block: TaskBlockPhase = step.definition_ref
                    with sessions() as db:
                        sitting = StudySession(subject_id=subject.id, day=step.day, phase=block.phase)
                        db.add(sitting)
                        db.commit()
                        sitting_id = sitting.id
                    successes = 0
                    while successes < block.successes_required:
                        key = (block.task, step.interface)
                        n = completed.get(key, 0) + 1
                        log_t = (math.log(first[block.task] * person.first_trial_factor)
                                 - person.learning_rate * math.log(n)
                                 + (person.log_ratio if step.interface == "pedal" else 0.0)
                                 + rng.normal(0.0, config.noise_sd))
                        success = rng.random() >= config.fail_probability
                        _record_trial(sessions, recorder, subject=subject, session_id=sitting_id, day=step.day,
                                      task=block.task, interface=step.interface, phase=block.phase,
                                      completion_s=math.exp(log_t), success=success, config=config, rng=rng,
                                      foot="right")
                        if success:
                            successes += 1
                            completed[key] = n
                    with sessions() as db:
                        sitting = db.get(StudySession, sitting_id)
                        sitting.ended_at = dt.datetime.now(dt.UTC)
                        db.commit()
                recorder.flush(timeout=60.0)
                logger.info("simulated subject %s (%s first)", person.code, assignment.interface_order[0])
    finally:
        engine.dispose()
    return truth


def export_zip(database_url: str, path: Path) -> Path:
    engine = make_engine(database_url)
    try:
        with path.open("wb") as f:
            for chunk in iter_zip(engine):
                f.write(chunk)
    finally:
        engine.dispose()
    return path


@dataclass(frozen=True)
class Recovery:
    """What the analysis recovered against the truth, with the tolerance it was judged by."""

    true_ratio: float
    ratios: dict[str, tuple[float, float, float]]  # task/phase -> (estimate, ci low, ci high)
    true_learning_rate: float
    learning_rate: float
    learning_rate_ci: tuple[float, float]
    learning_rate_tolerance: float

    @property
    def ratio_covered(self) -> dict[str, bool]:
        return {k: lo <= self.true_ratio <= hi for k, (_, lo, hi) in self.ratios.items()}

    @property
    def learning_rate_ok(self) -> bool:
        return abs(self.learning_rate - self.true_learning_rate) <= self.learning_rate_tolerance


LEARNING_RATE_TOLERANCE = 0.1
"""|b estimated - b true| allowed: with tiny.json's 4 trials a curve, the mean of the per-subject b has a
standard error of about 0.03 at 6-8 subjects (0.04 between subjects, 0.1 log-time noise); 0.1 is 3 of them."""


def recovery(numbers: Any, truth: Truth) -> Recovery:
    ratios = {}
    for task in ("peg", "wire"):
        for phase in ("task", "test"):
            keys = {"measure": "completion_time_s", "task": task, "phase": phase}
            ratios[f"{task}/{phase}"] = (numbers.get("comparison", "time ratio pedal/buttons", **keys),
                                         numbers.get("comparison", "ratio ci_low", **keys),
                                         numbers.get("comparison", "ratio ci_high", **keys))
    b = numbers.get("learning across subjects", "mean b", measure="completion_time_s")
    lo = numbers.get("learning across subjects", "ci_low", measure="completion_time_s")
    hi = numbers.get("learning across subjects", "ci_high", measure="completion_time_s")
    return Recovery(true_ratio=truth.config.pedal_time_ratio, ratios=ratios,
                    true_learning_rate=truth.config.learning_rate, learning_rate=b, learning_rate_ci=(lo, hi),
                    learning_rate_tolerance=LEARNING_RATE_TOLERANCE)


def simulate(out_dir: Path, *, config: SimulationConfig, definition_path: Path = DEFAULT_DEFINITION
             ) -> tuple[Truth, Recovery, Path]:
    """The whole proof: record, export, analyse (from the zip alone), compare with the truth."""
    from app.analysis.report import build_report

    out_dir.mkdir(parents=True, exist_ok=True)
    db_path = out_dir / "simulated.db"
    if db_path.exists():
        db_path.unlink()
    url = f"sqlite:///{db_path}"
    truth = run_study(url, config=config, definition_path=definition_path)
    zip_path = export_zip(url, out_dir / "all.zip")
    _files, numbers = build_report(zip_path, out_dir / "report", seed=config.seed)
    found = recovery(numbers, truth)
    (out_dir / "truth.json").write_text(json.dumps(truth.to_json(), indent=1), encoding="utf-8")
    (out_dir / "recovery.json").write_text(json.dumps(
        {**dataclasses.asdict(found), "ratio_covered": found.ratio_covered, "learning_rate_ok": found.learning_rate_ok},
        indent=1), encoding="utf-8")
    return truth, found, zip_path
