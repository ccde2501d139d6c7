"""The study's records as SQLAlchemy 2.0 typed models: the one description of every table.

Why one module: the Alembic migration, the recorder, the export and the API all read the same columns,
and the test that autogenerate finds no difference between these models and ``migrations/`` keeps the
two honest. Option strings are ``Literal`` aliases below, stored as short strings guarded by CHECK
constraints, so the CSV export shows words, not enum codes.

Time: every row that marks a moment keeps wall-clock UTC (``*_at``, for people) and, where it must line
up with samples, monotonic nanoseconds (``*_ns``, ``time.monotonic_ns()`` of the station process).

The audit log is append-only: :func:`_refuse_audit_changes` refuses updates and deletes of
:class:`AuditLog` through the ORM, and the migration adds database triggers that refuse them in SQL too.
Triggers can be dropped by whoever holds the database file, so the log is also tamper-evident: each row
holds the SHA-256 of its content chained to the previous row's hash (:func:`audit_digest`), and the
one-row ``audit_chain`` table holds the count and the last hash; ``python -m app audit verify`` checks
it. Writing the head first serialises audit writers, so the chain follows the ids on both backends.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from typing import Any, Literal, get_args

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
    event,
    text,
    update,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

Sex = Literal["female", "male", "other", "undisclosed"]
Leg = Literal["left", "right"]
BackupTest = Literal["step_forward", "one_leg_balance"]
Interface = Literal["pedal", "buttons"]
Task = Literal["peg", "wire"]
TrialPhase = Literal["practice", "task", "test"]
TrialStatus = Literal["running", "completed", "failed", "interrupted"]
CaptureStatus = Literal["running", "completed", "discarded", "interrupted"]
EventSource = Literal["experimenter", "observer", "station", "subject"]
# Which data a mapping accuracy row was scored on (app.mapping.evaluation): only held_out and
# diagonal_test are the report's accuracy; training is the model on its own fitting data.
Evaluation = Literal["held_out", "diagonal_test", "training"]

# Deterministic constraint names: Alembic can drop/compare them, and PostgreSQL and SQLite agree.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

# The site of a single-station database (SQLite, or PostgreSQL used by one station without STATION_SITE).
LOCAL_SITE = "local"
SITE_LENGTH = 40


def _site_column() -> Mapped[str]:
    """Which station wrote the row (STATION_SITE): stamped on insert from the session (see stamp_site)."""
    return mapped_column(String(SITE_LENGTH), default=LOCAL_SITE, server_default=LOCAL_SITE, index=True)


# SQLite only auto-increments an INTEGER PRIMARY KEY (the rowid alias); BIGINT would need explicit ids.
BigId = BigInteger().with_variant(Integer(), "sqlite")


def utcnow() -> dt.datetime:
    """Aware UTC now: the only wall clock the records use."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite stores naive text, so re-attach UTC)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column; use datetime.now(UTC)")
        return value.astimezone(dt.UTC)

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def _in(column: str, alias: Any) -> str:
    """CHECK expression allowing exactly the values of a Literal alias."""
    values = ", ".join(f"'{v}'" for v in get_args(alias))
    return f"{column} IN ({values})"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def table_of(model: type[Base]) -> Table:
    """The Table a mapped class is declared on: ``model.__table__``, typed as the Table it is here
    (SQLAlchemy types ``__table__`` as any FromClause; every model of this app declares a table)."""
    table = model.__table__
    assert isinstance(table, Table), f"{model.__name__} is not mapped to a Table"
    return table


class Study(Base):
    """One study run on this station, built from a definition file in ``experiments/``."""

    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    definition_name: Mapped[str] = mapped_column(String(100))
    # The definition as loaded, so a record says which numbers the study ran under even if the file changes.
    definition: Mapped[dict[str, Any]] = mapped_column(JSON)
    seed: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    subjects: Mapped[list[Subject]] = relationship(back_populates="study")


class Subject(Base):
    """A participant under a pseudonymous code (no names are stored anywhere)."""

    __tablename__ = "subjects"
    __table_args__ = (
        UniqueConstraint("study_id", "code", name="uq_subjects_study_id_code"),
        CheckConstraint(_in("sex", Sex), name="sex"),
        CheckConstraint("age IS NULL OR (age >= 0 AND age < 150)", name="age"),
        CheckConstraint(f"dominant_leg IS NULL OR {_in('dominant_leg', Leg)}", name="dominant_leg"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    code: Mapped[str] = mapped_column(String(40))
    site: Mapped[str] = _site_column()  # the site that enrolled the subject
    sex: Mapped[str] = mapped_column(String(12))
    age: Mapped[int | None] = mapped_column(Integer)
    dominant_leg: Mapped[str | None] = mapped_column(String(5))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    study: Mapped[Study] = relationship(back_populates="subjects")


class Schedule(Base):
    """A subject's counterbalanced interface order, with the seed that drew it (one row per subject)."""

    __tablename__ = "schedules"
    __table_args__ = (
        CheckConstraint(_in("first_interface", Interface), name="first_interface"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), unique=True)
    counterbalance_group: Mapped[int] = mapped_column(Integer)
    first_interface: Mapped[str] = mapped_column(String(8))
    # Comma-separated interface names in the order the subject uses them, e.g. "pedal,buttons".
    interface_order: Mapped[str] = mapped_column(String(40))
    seed: Mapped[int] = mapped_column(Integer)
    subject_index: Mapped[int] = mapped_column(Integer)  # 0-based enrolment order; with seed fixes the draw
    tie_broken: Mapped[bool] = mapped_column(Boolean)  # the groups were level and the seeded draw chose
    site: Mapped[str] = _site_column()  # the station whose arrival the draw counted
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class StudySession(Base):
    """One sitting of a subject: a protocol day and phase, with when it started and ended."""

    __tablename__ = "sessions"
    __table_args__ = (CheckConstraint("day >= 1", name="day"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    day: Mapped[int] = mapped_column(Integer)
    phase: Mapped[str] = mapped_column(String(40))
    site: Mapped[str] = _site_column()
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)


class DominantLegResult(Base):
    """A3.2: three kicks, the subject's self-report, the backup test when they disagree, the result."""

    __tablename__ = "dominant_leg_results"
    __table_args__ = tuple(
        CheckConstraint(f"{c} IS NULL OR {_in(c, Leg)}", name=c)
        for c in ("kick1", "kick2", "kick3", "self_report", "backup_result", "result")
    ) + (CheckConstraint(f"backup_test IS NULL OR {_in('backup_test', BackupTest)}", name="backup_test"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), unique=True)
    kick1: Mapped[str | None] = mapped_column(String(5))
    kick2: Mapped[str | None] = mapped_column(String(5))
    kick3: Mapped[str | None] = mapped_column(String(5))
    self_report: Mapped[str | None] = mapped_column(String(5))
    backup_test: Mapped[str | None] = mapped_column(String(20))
    backup_result: Mapped[str | None] = mapped_column(String(5))
    result: Mapped[str | None] = mapped_column(String(5))
    # Which rule of app.study.dominant_leg decided (kicks_agree, backup_required, ...).
    rule: Mapped[str | None] = mapped_column(String(40))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)


class CalibrationCapture(Base):
    """A3.3: one guided movement (interface, direction, repetition); its samples carry its id."""

    __tablename__ = "calibration_captures"
    __table_args__ = (
        CheckConstraint(_in("interface", Interface), name="interface"),
        CheckConstraint(_in("status", CaptureStatus), name="status"),
        CheckConstraint("repetition >= 1", name="repetition"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id"))
    interface: Mapped[str] = mapped_column(String(8))
    # "rest", one of the 8 single directions, a diagonal, or a button name (interface 2).
    direction: Mapped[str] = mapped_column(String(40))
    repetition: Mapped[int] = mapped_column(Integer)
    site: Mapped[str] = _site_column()
    status: Mapped[str] = mapped_column(String(12), default="running")
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
    started_ns: Mapped[int] = mapped_column(BigInteger)
    ended_ns: Mapped[int | None] = mapped_column(BigInteger)


class MappingModel(Base):
    """A subject's fitted mapping (Ch. 4) as the mapping code's JSON; one active model per subject."""

    __tablename__ = "mapping_models"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    method: Mapped[str] = mapped_column(String(40))
    model: Mapped[dict[str, Any]] = mapped_column(JSON)
    active: Mapped[bool] = mapped_column(Boolean, default=False)
    # The rate the captures were decimated to before fitting and scoring (report: 50 Hz); None = the
    # recorded rate (and every model stored before revision 0003).
    rate_hz: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    accuracy: Mapped[list[MappingAccuracy]] = relationship(
        back_populates="model", order_by="MappingAccuracy.id", cascade="all, delete-orphan"
    )


class MappingAccuracy(Base):
    """One row of a model's accuracy table: how well it recognised one direction of the test captures."""

    __tablename__ = "mapping_accuracy"
    __table_args__ = (
        UniqueConstraint("model_id", "evaluation", "direction",
                         name="uq_mapping_accuracy_model_id_evaluation_direction"),
        CheckConstraint("n_correct >= 0 AND n_correct <= n_samples", name="counts"),
        CheckConstraint(_in("evaluation", Evaluation), name="evaluation"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("mapping_models.id"), index=True)
    # Rows stored before revision 0003 scored the model on its own fitting data: "training".
    evaluation: Mapped[str] = mapped_column(String(14), default="training", server_default="training")
    direction: Mapped[str] = mapped_column(String(40))
    n_samples: Mapped[int] = mapped_column(Integer)
    n_correct: Mapped[int] = mapped_column(Integer)
    accuracy: Mapped[float] = mapped_column(Float)  # n_correct / n_samples, 0..1
    # Mean angle between the mapped and the intended direction, radians (None when not computed).
    mean_error_rad: Mapped[float | None] = mapped_column(Float)

    model: Mapped[MappingModel] = relationship(back_populates="accuracy")


class Trial(Base):
    """One attempt at a task with one interface, and its summary figures (A3.4)."""

    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint(
            "subject_id", "task", "interface", "phase", "index", name="uq_trials_subject_id_slot"
        ),
        CheckConstraint(_in("task", Task), name="task"),
        CheckConstraint(_in("interface", Interface), name="interface"),
        CheckConstraint(_in("phase", TrialPhase), name="phase"),
        CheckConstraint(_in("status", TrialStatus), name="status"),
        CheckConstraint(f"foot IS NULL OR {_in('foot', Leg)}", name="foot"),
        # One running trial per subject, enforced by the database, not only by the API's 409.
        Index(
            "uq_trials_one_running",
            "subject_id",
            unique=True,
            sqlite_where=text("status = 'running'"),
            postgresql_where=text("status = 'running'"),
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id"))
    task: Mapped[str] = mapped_column(String(8))
    interface: Mapped[str] = mapped_column(String(8))
    phase: Mapped[str] = mapped_column(String(10))
    index: Mapped[int] = mapped_column(Integer)  # 1-based attempt number in (task, interface, phase)
    site: Mapped[str] = _site_column()  # the station it runs at: "the running trial" is per site
    day: Mapped[int | None] = mapped_column(Integer)  # protocol day (A3: 2-3 task, 4 test)
    arrangement_index: Mapped[int | None] = mapped_column(Integer)  # peg arrangement, None for wire
    # The foot on the interface (A3.1: the dominant one); None when no dominant leg was decided yet.
    foot: Mapped[str | None] = mapped_column(String(5))
    # The layout the trial ran on (A3.4): wire path and plates for the wire task, the tool for both.
    wire_path: Mapped[str | None] = mapped_column(String(40))
    start_plate: Mapped[str | None] = mapped_column(String(1))
    finish_plate: Mapped[str | None] = mapped_column(String(1))
    tool: Mapped[str | None] = mapped_column(String(8))
    status: Mapped[str] = mapped_column(String(12), default="running")
    completion_time_s: Mapped[float | None] = mapped_column(Float)
    # A3.4.1 (2): the conductor's button presses (wrong_movement events). The report's measure.
    wrong_movements: Mapped[int] = mapped_column(Integer, default=0)
    # The simulation's own wrong-area hits (wrong_hit events); None when no run of the loop measured it.
    # Neither count ever writes the other.
    sim_wrong_hits: Mapped[int | None] = mapped_column(Integer)
    collisions_count: Mapped[int] = mapped_column(Integer, default=0)
    collisions_duration_s: Mapped[float] = mapped_column(Float, default=0.0)
    eye_checks_count: Mapped[int] = mapped_column(Integer, default=0)
    eye_checks_duration_s: Mapped[float] = mapped_column(Float, default=0.0)
    interrupted_reason: Mapped[str | None] = mapped_column(Text)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
    started_ns: Mapped[int] = mapped_column(BigInteger)
    ended_ns: Mapped[int | None] = mapped_column(BigInteger)


class Break(Base):
    """A rest the protocol prescribes (A3.4: 5 minutes after 5 peg / 3 wire successes)."""

    __tablename__ = "breaks"
    __table_args__ = (
        CheckConstraint(_in("task", Task), name="task"),
        CheckConstraint(_in("interface", Interface), name="interface"),
        CheckConstraint(_in("phase", TrialPhase), name="phase"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    task: Mapped[str] = mapped_column(String(8))
    interface: Mapped[str] = mapped_column(String(8))
    phase: Mapped[str] = mapped_column(String(10))
    after_successes: Mapped[int] = mapped_column(Integer)
    duration_s: Mapped[float] = mapped_column(Float)  # prescribed length, from the study definition
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)


class Event(Base):
    """Something that happened at a moment: from people (eye check, wrong movement, note) or the station."""

    __tablename__ = "events"
    __table_args__ = (
        CheckConstraint(_in("source", EventSource), name="source"),
        Index("ix_events_trial_id_t_ns", "trial_id", "t_ns"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int | None] = mapped_column(ForeignKey("subjects.id"), index=True)
    trial_id: Mapped[int | None] = mapped_column(ForeignKey("trials.id"))
    capture_id: Mapped[int | None] = mapped_column(ForeignKey("calibration_captures.id"))
    type: Mapped[str] = mapped_column(String(40))
    source: Mapped[str] = mapped_column(String(12))
    site: Mapped[str] = _site_column()
    t_ns: Mapped[int] = mapped_column(BigInteger)
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    # The trial's task clock at the moment (peg: from the first light; wire: from leaving the start
    # plate), s; None outside a run of the loop or before its clock started.
    task_clock_s: Mapped[float | None] = mapped_column(Float)
    payload: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # A client-chosen key: a retried post with the same key returns the first event instead of a copy.
    idempotency_key: Mapped[str | None] = mapped_column(String(100), unique=True)


SAMPLE_COUNT_COLUMNS = tuple(f"c{i}" for i in range(1, 9))
SAMPLE_NEWTON_COLUMNS = tuple(f"n{i}" for i in range(1, 9))
SAMPLE_BUTTON_COLUMNS = ("buttons_mask", "speed_level")
SAMPLE_SIGNAL_COLUMNS = ("signal_fx", "signal_fy", "signal_fz", "signal_m")
SAMPLE_COMMAND_COLUMNS = ("cmd_vx", "cmd_vy", "cmd_vz", "cmd_wz")
SAMPLE_POSE_COLUMNS = ("tool_x", "tool_y", "tool_z", "tool_yaw")
SAMPLE_JOINT_COLUMNS = tuple(f"j{i}" for i in range(1, 7))


class SampleBlock(Base):
    """About 100 ms of control ticks (or capture frames) of one trial or capture, columns compressed.

    Per sample: what drove the arm (pedal counts and tared newtons, or the button mask and speed level),
    the mapped signal, the gated velocity command, the tool pose and joints, t_ns and seq: every column
    of app/db/blocks.py SAMPLE_FIELDS; ``kind`` says whether they are ticks or frames. ``data`` is their
    compressed arrays (app/db/blocks.py encode_block); ``t0_ns``/``t1_ns`` the first and last t_ns, ``n`` the count, so a range or a count is
    found without decoding. A block belongs to a trial or to a capture (or neither, e.g. free practice).
    Read samples with app/db/blocks.py read_samples, never from this table directly.
    """

    __tablename__ = "sample_blocks"
    __table_args__ = (
        Index("ix_sample_blocks_trial_id_t0_ns", "trial_id", "t0_ns"),
        Index("ix_sample_blocks_capture_id_t0_ns", "capture_id", "t0_ns"),
        CheckConstraint("n > 0 AND t1_ns >= t0_ns", name="span"),
        CheckConstraint("kind IN ('tick', 'frame')", name="sample_kind"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trial_id: Mapped[int | None] = mapped_column(ForeignKey("trials.id"))
    capture_id: Mapped[int | None] = mapped_column(ForeignKey("calibration_captures.id"))
    t0_ns: Mapped[int] = mapped_column(BigInteger)
    t1_ns: Mapped[int] = mapped_column(BigInteger)
    n: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    # tick: one row per control tick (what drove the arm, where it went); frame: one row per device frame
    # as the link received it (a capture's samples, and every pedal frame of a recorded pedal run, kept
    # beside its ticks: a late loop maps only the newest frame, the record keeps them all)
    kind: Mapped[str] = mapped_column(String(5), default="tick", server_default="tick")


class QuestionnaireAnswer(Base):
    """A3.6 answers of one subject about one interface. Q1-Q3: 1..5 agreement; Q4-Q6: 1..3."""

    __tablename__ = "questionnaire_answers"
    __table_args__ = (
        UniqueConstraint("subject_id", "interface", name="uq_questionnaire_answers_subject_id_interface"),
        CheckConstraint(_in("interface", Interface), name="interface"),
        CheckConstraint("q1 BETWEEN 1 AND 5 AND q2 BETWEEN 1 AND 5 AND q3 BETWEEN 1 AND 5", name="agree"),
        CheckConstraint("q4 BETWEEN 1 AND 3 AND q5 BETWEEN 1 AND 3 AND q6 BETWEEN 1 AND 3", name="three"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    interface: Mapped[str] = mapped_column(String(8))
    q1: Mapped[int] = mapped_column(Integer)
    q2: Mapped[int] = mapped_column(Integer)
    q3: Mapped[int] = mapped_column(Integer)
    q4: Mapped[int] = mapped_column(Integer)
    q4_text: Mapped[str | None] = mapped_column(Text)
    q5: Mapped[int] = mapped_column(Integer)
    q6: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class AuditLog(Base):
    """Who changed what, when, from which value to which, and why. Append-only."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    who: Mapped[str] = mapped_column(String(60))
    action: Mapped[str] = mapped_column(String(12))  # "create" or "update"
    table_name: Mapped[str] = mapped_column(String(40))
    row_id: Mapped[int | None] = mapped_column(Integer)
    field: Mapped[str | None] = mapped_column(String(40))
    old_value: Mapped[str | None] = mapped_column(Text)
    new_value: Mapped[str | None] = mapped_column(Text)
    reason: Mapped[str | None] = mapped_column(Text)
    # The station that wrote the row; hashed with it unless "local" (rows before revision 0007 are).
    site: Mapped[str] = _site_column()
    # SHA-256 (hex) of the previous row's hash and this row's content: see audit_digest.
    prev_hash: Mapped[str | None] = mapped_column(String(64))
    hash: Mapped[str | None] = mapped_column(String(64))


class AuditChain(Base):
    """The head of the audit hash chain (one row, id 1): how many rows are chained and the last hash.

    A deleted last row or a truncated tail would leave a chain that still verifies; the head says
    how long it must be. Every audit write updates it first, which also serialises the writers.
    """

    __tablename__ = "audit_chain"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rows: Mapped[int] = mapped_column(Integer, default=0)
    last_hash: Mapped[str] = mapped_column(String(64))


AUDIT_GENESIS = "0" * 64  # the "previous hash" of the first row


def audit_digest(
    prev_hash: str, *, at: dt.datetime, who: str, action: str, table_name: str, row_id: int | None,
    field: str | None, old_value: str | None, new_value: str | None, reason: str | None,
    site: str = LOCAL_SITE,
) -> str:
    """The hash of one audit row: SHA-256 over the previous hash and the row's fields as JSON.

    ``at`` is written with microseconds in UTC, the precision both SQLite and PostgreSQL keep. A row
    written by a named site (STATION_SITE) hashes its site last, so moving a row to another site breaks
    the chain; a "local" row hashes as every row did before sites existed, so old chains still verify.
    """
    stamp = at.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    body = [prev_hash, stamp, who, action, table_name, row_id, field, old_value, new_value, reason]
    if site != LOCAL_SITE:
        body.append(site)
    return hashlib.sha256(json.dumps(body, ensure_ascii=False, separators=(",", ":")).encode()).hexdigest()


class AuditLogImmutableError(RuntimeError):
    """Raised when code tries to change or delete an audit row."""


@event.listens_for(AuditLog, "before_update")
def _refuse_audit_update(mapper: Any, connection: Any, target: AuditLog) -> None:
    raise AuditLogImmutableError(f"audit_log row {target.id} is append-only; it cannot be updated")


@event.listens_for(AuditLog, "before_delete")
def _refuse_audit_delete(mapper: Any, connection: Any, target: AuditLog) -> None:
    raise AuditLogImmutableError(f"audit_log row {target.id} is append-only; it cannot be deleted")


@event.listens_for(Session, "do_orm_execute")
def _refuse_audit_changes(state: Any) -> None:
    """Bulk ``update(AuditLog)`` / ``delete(AuditLog)`` statements bypass the mapper events: refuse them."""
    if not (state.is_update or state.is_delete):
        return
    for mapper in state.all_mappers:
        if mapper.class_ is AuditLog:
            raise AuditLogImmutableError("audit_log is append-only; bulk update/delete refused")


def session_site(session: Session) -> str:
    """The site of the station this session writes for (app.db.session.make_sessionmaker's ``site``)."""
    return str(session.info.get("site") or LOCAL_SITE)


@event.listens_for(Session, "before_flush")
def stamp_site(session: Session, flush_context: Any, instances: Any) -> None:
    """Every new row with a ``site`` column gets the session's site unless the code set one: one place,
    so no write path can forget it (a site's running trial and its export depend on it)."""
    site = session_site(session)
    for obj in session.new:
        if "site" in type(obj).__dict__ and getattr(obj, "site", None) is None:
            obj.site = site


def audit(
    session: Session,
    *,
    who: str,
    action: Literal["create", "update"],
    table_name: str,
    row_id: int | None,
    field: str | None = None,
    old_value: Any = None,
    new_value: Any = None,
    reason: str | None = None,
) -> AuditLog:
    """Add one audit row to ``session``, chained to the last one (committed with the change it describes).

    The head row is updated before it is read: on SQLite that takes the write lock, on PostgreSQL the
    row lock, so two sessions never chain onto the same previous row; both are held until the commit.
    That holds across stations too (several sites on one PostgreSQL database): a second writer's UPDATE
    waits for the first's commit and then reads the head it left, and the row's id is drawn after the
    lock, so ids follow the chain (tests/multisite/test_concurrency.py writes from many sessions at once).
    """
    head = session.execute(
        update(AuditChain).where(AuditChain.id == 1).values(rows=AuditChain.rows + 1)
        .returning(AuditChain.last_hash)
        .execution_options(synchronize_session=False)
    ).scalar_one_or_none()
    if head is None:
        raise RuntimeError("audit_chain has no head row: the database is not migrated to 0002")
    values: dict[str, Any] = {
        "at": utcnow(), "who": who, "action": action, "table_name": table_name, "row_id": row_id,
        "field": field, "old_value": None if old_value is None else str(old_value),
        "new_value": None if new_value is None else str(new_value), "reason": reason,
        "site": session_site(session),
    }
    digest = audit_digest(head, **values)
    entry = AuditLog(**values, prev_hash=head, hash=digest)
    session.add(entry)
    session.execute(
        update(AuditChain).where(AuditChain.id == 1).values(last_hash=digest)
        .execution_options(synchronize_session=False)
    )
    return entry


# -- accounts (app/auth): who may sign in, with which role ---------------------------------------------------
Role = Literal["experimenter", "observer", "admin"]


class Account(Base):
    """A person or a lab script that signs in; one role each. Disabled accounts are kept (the audit names
    them) but can no longer sign in or use their tokens."""

    __tablename__ = "accounts"
    __table_args__ = (CheckConstraint(_in("role", Role), name="role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(60), unique=True)
    role: Mapped[str] = mapped_column(String(12))
    # argon2id (argon2-cffi); NULL: the account signs in with API tokens only
    password_hash: Mapped[str | None] = mapped_column(String(200))
    disabled: Mapped[bool] = mapped_column(Boolean, default=False, server_default=text("false"))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    last_sign_in_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)


class ApiToken(Base):
    """A Bearer token of an account, stored as its SHA-256 (the token itself is shown once)."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    account_id: Mapped[int] = mapped_column(ForeignKey("accounts.id"), index=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False, server_default=text("false"))
    last_used_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)  # to the minute (one write a minute)


class WebSession(Base):
    """A page sign-in, kept here so that it can end: the cookie carries its key (signed), and sign-out, a
    password change or disabling the account end it at once. An ended session never comes back."""

    __tablename__ = "web_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    account_id: Mapped[int] = mapped_column(ForeignKey("accounts.id"), index=True)
    key_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
    ended_why: Mapped[str | None] = mapped_column(String(40))  # signed out, password changed, account disabled


class ScreenPass(Base):
    """The subject's monitor signed in for one subject's screen only (issue 23): the console makes it, the
    experimenter ends it. Its one-time link (``link_sha256``) is exchanged on the monitor for a cookie
    carrying ``key_sha256``'s key, valid for that subject's screen, its questionnaire and the e-stop."""

    __tablename__ = "screen_passes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    link_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    key_sha256: Mapped[str | None] = mapped_column(String(64), unique=True)  # set when the link is opened
    created_by: Mapped[str] = mapped_column(String(60))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime)
    opened_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
    ended_why: Mapped[str | None] = mapped_column(String(60))


class SignInLink(Base):
    """The one-time link a first start writes to the log: it creates the first admin account."""

    __tablename__ = "sign_in_links"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime)
    used_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime)
