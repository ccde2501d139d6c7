"""Initial schema: every table of app.db.models, and the audit log's append-only triggers.

Revision ID: 0001
Revises:
Create Date: 2026-12-13 22:02:15.412774+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


# The audit log is append-only in SQL too, so a hand-run UPDATE/DELETE is refused, not only the ORM's.
_SQLITE_TRIGGERS = (
    "CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
    "CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
)
_POSTGRES_TRIGGERS = (
    "CREATE FUNCTION audit_log_refuse_change() RETURNS trigger LANGUAGE plpgsql AS $$ "
    "BEGIN RAISE EXCEPTION 'audit_log is append-only'; END $$",
    "CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log "
    "FOR EACH ROW EXECUTE FUNCTION audit_log_refuse_change()",
    "CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log "
    "FOR EACH ROW EXECUTE FUNCTION audit_log_refuse_change()",
)


def _create_audit_triggers() -> None:
    dialect = op.get_bind().dialect.name
    statements = {"sqlite": _SQLITE_TRIGGERS, "postgresql": _POSTGRES_TRIGGERS}.get(dialect, ())
    for statement in statements:
        op.execute(statement)


def _drop_audit_triggers() -> None:
    dialect = op.get_bind().dialect.name
    if dialect in ("sqlite", "postgresql"):
        on = " ON audit_log" if dialect == "postgresql" else ""
        op.execute(f"DROP TRIGGER IF EXISTS audit_log_no_update{on}")
        op.execute(f"DROP TRIGGER IF EXISTS audit_log_no_delete{on}")
    if dialect == "postgresql":
        op.execute("DROP FUNCTION IF EXISTS audit_log_refuse_change()")


def upgrade() -> None:
    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("who", sa.String(length=60), nullable=False),
        sa.Column("action", sa.String(length=12), nullable=False),
        sa.Column("table_name", sa.String(length=40), nullable=False),
        sa.Column("row_id", sa.Integer(), nullable=True),
        sa.Column("field", sa.String(length=40), nullable=True),
        sa.Column("old_value", sa.Text(), nullable=True),
        sa.Column("new_value", sa.Text(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_log")),
    )
    op.create_table(
        "studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("definition_name", sa.String(length=100), nullable=False),
        sa.Column("definition", sa.JSON(), nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_studies")),
        sa.UniqueConstraint("name", name=op.f("uq_studies_name")),
    )
    op.create_table(
        "subjects",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("code", sa.String(length=40), nullable=False),
        sa.Column("sex", sa.String(length=12), nullable=False),
        sa.Column("age", sa.Integer(), nullable=True),
        sa.Column("dominant_leg", sa.String(length=5), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "dominant_leg IS NULL OR dominant_leg IN ('left', 'right')", name=op.f("ck_subjects_dominant_leg")
        ),
        sa.CheckConstraint("sex IN ('female', 'male', 'other', 'undisclosed')", name=op.f("ck_subjects_sex")),
        sa.CheckConstraint("age IS NULL OR (age >= 0 AND age < 150)", name=op.f("ck_subjects_age")),
        sa.ForeignKeyConstraint(["study_id"], ["studies.id"], name=op.f("fk_subjects_study_id_studies")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_subjects")),
        sa.UniqueConstraint("study_id", "code", name="uq_subjects_study_id_code"),
    )
    op.create_index(op.f("ix_subjects_study_id"), "subjects", ["study_id"], unique=False)

    op.create_table(
        "dominant_leg_results",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("kick1", sa.String(length=5), nullable=True),
        sa.Column("kick2", sa.String(length=5), nullable=True),
        sa.Column("kick3", sa.String(length=5), nullable=True),
        sa.Column("self_report", sa.String(length=5), nullable=True),
        sa.Column("backup_test", sa.String(length=20), nullable=True),
        sa.Column("backup_result", sa.String(length=5), nullable=True),
        sa.Column("result", sa.String(length=5), nullable=True),
        sa.Column("rule", sa.String(length=40), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "backup_result IS NULL OR backup_result IN ('left', 'right')",
            name=op.f("ck_dominant_leg_results_backup_result"),
        ),
        sa.CheckConstraint(
            "backup_test IS NULL OR backup_test IN ('step_forward', 'one_leg_balance')",
            name=op.f("ck_dominant_leg_results_backup_test"),
        ),
        sa.CheckConstraint(
            "kick1 IS NULL OR kick1 IN ('left', 'right')", name=op.f("ck_dominant_leg_results_kick1")
        ),
        sa.CheckConstraint(
            "kick2 IS NULL OR kick2 IN ('left', 'right')", name=op.f("ck_dominant_leg_results_kick2")
        ),
        sa.CheckConstraint(
            "kick3 IS NULL OR kick3 IN ('left', 'right')", name=op.f("ck_dominant_leg_results_kick3")
        ),
        sa.CheckConstraint(
            "result IS NULL OR result IN ('left', 'right')", name=op.f("ck_dominant_leg_results_result")
        ),
        sa.CheckConstraint(
            "self_report IS NULL OR self_report IN ('left', 'right')",
            name=op.f("ck_dominant_leg_results_self_report"),
        ),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_dominant_leg_results_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_dominant_leg_results")),
        sa.UniqueConstraint("subject_id", name=op.f("uq_dominant_leg_results_subject_id")),
    )
    op.create_table(
        "mapping_models",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("method", sa.String(length=40), nullable=False),
        sa.Column("model", sa.JSON(), nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_mapping_models_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_mapping_models")),
    )
    op.create_index(op.f("ix_mapping_models_subject_id"), "mapping_models", ["subject_id"], unique=False)

    op.create_table(
        "questionnaire_answers",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("interface", sa.String(length=8), nullable=False),
        sa.Column("q1", sa.Integer(), nullable=False),
        sa.Column("q2", sa.Integer(), nullable=False),
        sa.Column("q3", sa.Integer(), nullable=False),
        sa.Column("q4", sa.Integer(), nullable=False),
        sa.Column("q4_text", sa.Text(), nullable=True),
        sa.Column("q5", sa.Integer(), nullable=False),
        sa.Column("q6", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "interface IN ('pedal', 'buttons')", name=op.f("ck_questionnaire_answers_interface")
        ),
        sa.CheckConstraint(
            "q1 BETWEEN 1 AND 5 AND q2 BETWEEN 1 AND 5 AND q3 BETWEEN 1 AND 5",
            name=op.f("ck_questionnaire_answers_agree"),
        ),
        sa.CheckConstraint(
            "q4 BETWEEN 1 AND 3 AND q5 BETWEEN 1 AND 3 AND q6 BETWEEN 1 AND 3",
            name=op.f("ck_questionnaire_answers_three"),
        ),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_questionnaire_answers_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_questionnaire_answers")),
        sa.UniqueConstraint("subject_id", "interface", name="uq_questionnaire_answers_subject_id_interface"),
    )
    op.create_index(
        op.f("ix_questionnaire_answers_subject_id"), "questionnaire_answers", ["subject_id"], unique=False
    )

    op.create_table(
        "schedules",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("counterbalance_group", sa.Integer(), nullable=False),
        sa.Column("first_interface", sa.String(length=8), nullable=False),
        sa.Column("interface_order", sa.String(length=40), nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("subject_index", sa.Integer(), nullable=False),
        sa.Column("tie_broken", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "first_interface IN ('pedal', 'buttons')", name=op.f("ck_schedules_first_interface")
        ),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_schedules_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_schedules")),
        sa.UniqueConstraint("subject_id", name=op.f("uq_schedules_subject_id")),
    )
    op.create_table(
        "sessions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("day", sa.Integer(), nullable=False),
        sa.Column("phase", sa.String(length=40), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("day >= 1", name=op.f("ck_sessions_day")),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_sessions_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sessions")),
    )
    op.create_index(op.f("ix_sessions_subject_id"), "sessions", ["subject_id"], unique=False)

    op.create_table(
        "calibration_captures",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("interface", sa.String(length=8), nullable=False),
        sa.Column("direction", sa.String(length=40), nullable=False),
        sa.Column("repetition", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=12), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_ns", sa.BigInteger(), nullable=False),
        sa.Column("ended_ns", sa.BigInteger(), nullable=True),
        sa.CheckConstraint(
            "interface IN ('pedal', 'buttons')", name=op.f("ck_calibration_captures_interface")
        ),
        sa.CheckConstraint(
            "status IN ('running', 'completed', 'discarded', 'interrupted')",
            name=op.f("ck_calibration_captures_status"),
        ),
        sa.CheckConstraint("repetition >= 1", name=op.f("ck_calibration_captures_repetition")),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.id"], name=op.f("fk_calibration_captures_session_id_sessions")
        ),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name=op.f("fk_calibration_captures_subject_id_subjects")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_calibration_captures")),
    )
    op.create_index(
        op.f("ix_calibration_captures_subject_id"), "calibration_captures", ["subject_id"], unique=False
    )

    op.create_table(
        "mapping_accuracy",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("model_id", sa.Integer(), nullable=False),
        sa.Column("direction", sa.String(length=40), nullable=False),
        sa.Column("n_samples", sa.Integer(), nullable=False),
        sa.Column("n_correct", sa.Integer(), nullable=False),
        sa.Column("accuracy", sa.Float(), nullable=False),
        sa.Column("mean_error_rad", sa.Float(), nullable=True),
        sa.CheckConstraint(
            "n_correct >= 0 AND n_correct <= n_samples", name=op.f("ck_mapping_accuracy_counts")
        ),
        sa.ForeignKeyConstraint(
            ["model_id"], ["mapping_models.id"], name=op.f("fk_mapping_accuracy_model_id_mapping_models")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_mapping_accuracy")),
        sa.UniqueConstraint("model_id", "direction", name="uq_mapping_accuracy_model_id_direction"),
    )
    op.create_index(op.f("ix_mapping_accuracy_model_id"), "mapping_accuracy", ["model_id"], unique=False)

    op.create_table(
        "trials",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("task", sa.String(length=8), nullable=False),
        sa.Column("interface", sa.String(length=8), nullable=False),
        sa.Column("phase", sa.String(length=10), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("day", sa.Integer(), nullable=True),
        sa.Column("arrangement_index", sa.Integer(), nullable=True),
        sa.Column("status", sa.String(length=12), nullable=False),
        sa.Column("completion_time_s", sa.Float(), nullable=True),
        sa.Column("wrong_movements", sa.Integer(), nullable=False),
        sa.Column("collisions_count", sa.Integer(), nullable=False),
        sa.Column("collisions_duration_s", sa.Float(), nullable=False),
        sa.Column("eye_checks_count", sa.Integer(), nullable=False),
        sa.Column("eye_checks_duration_s", sa.Float(), nullable=False),
        sa.Column("interrupted_reason", sa.Text(), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_ns", sa.BigInteger(), nullable=False),
        sa.Column("ended_ns", sa.BigInteger(), nullable=True),
        sa.CheckConstraint("interface IN ('pedal', 'buttons')", name=op.f("ck_trials_interface")),
        sa.CheckConstraint("phase IN ('practice', 'task', 'test')", name=op.f("ck_trials_phase")),
        sa.CheckConstraint(
            "status IN ('running', 'completed', 'failed', 'interrupted')", name=op.f("ck_trials_status")
        ),
        sa.CheckConstraint("task IN ('peg', 'wire')", name=op.f("ck_trials_task")),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], name=op.f("fk_trials_session_id_sessions")),
        sa.ForeignKeyConstraint(["subject_id"], ["subjects.id"], name=op.f("fk_trials_subject_id_subjects")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_trials")),
        sa.UniqueConstraint(
            "subject_id", "task", "interface", "phase", "index", name="uq_trials_subject_id_slot"
        ),
    )
    op.create_index(op.f("ix_trials_subject_id"), "trials", ["subject_id"], unique=False)
    op.create_index(
        "uq_trials_one_running",
        "trials",
        ["subject_id"],
        unique=True,
        sqlite_where=sa.text("status = 'running'"),
        postgresql_where=sa.text("status = 'running'"),
    )

    op.create_table(
        "breaks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("task", sa.String(length=8), nullable=False),
        sa.Column("interface", sa.String(length=8), nullable=False),
        sa.Column("phase", sa.String(length=10), nullable=False),
        sa.Column("after_successes", sa.Integer(), nullable=False),
        sa.Column("duration_s", sa.Float(), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("interface IN ('pedal', 'buttons')", name=op.f("ck_breaks_interface")),
        sa.CheckConstraint("phase IN ('practice', 'task', 'test')", name=op.f("ck_breaks_phase")),
        sa.CheckConstraint("task IN ('peg', 'wire')", name=op.f("ck_breaks_task")),
        sa.ForeignKeyConstraint(["subject_id"], ["subjects.id"], name=op.f("fk_breaks_subject_id_subjects")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_breaks")),
    )
    op.create_index(op.f("ix_breaks_subject_id"), "breaks", ["subject_id"], unique=False)

    op.create_table(
        "events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=True),
        sa.Column("trial_id", sa.Integer(), nullable=True),
        sa.Column("capture_id", sa.Integer(), nullable=True),
        sa.Column("type", sa.String(length=40), nullable=False),
        sa.Column("source", sa.String(length=12), nullable=False),
        sa.Column("t_ns", sa.BigInteger(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("payload", sa.JSON(), nullable=True),
        sa.Column("idempotency_key", sa.String(length=100), nullable=True),
        sa.CheckConstraint(
            "source IN ('experimenter', 'observer', 'station', 'subject')", name=op.f("ck_events_source")
        ),
        sa.ForeignKeyConstraint(
            ["capture_id"],
            ["calibration_captures.id"],
            name=op.f("fk_events_capture_id_calibration_captures"),
        ),
        sa.ForeignKeyConstraint(["subject_id"], ["subjects.id"], name=op.f("fk_events_subject_id_subjects")),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name=op.f("fk_events_trial_id_trials")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_events")),
        sa.UniqueConstraint("idempotency_key", name=op.f("uq_events_idempotency_key")),
    )
    op.create_index(op.f("ix_events_subject_id"), "events", ["subject_id"], unique=False)
    op.create_index("ix_events_trial_id_t_ns", "events", ["trial_id", "t_ns"], unique=False)

    op.create_table(
        "samples",
        sa.Column(
            "id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), autoincrement=True, nullable=False
        ),
        sa.Column("trial_id", sa.Integer(), nullable=True),
        sa.Column("capture_id", sa.Integer(), nullable=True),
        sa.Column("t_ns", sa.BigInteger(), nullable=False),
        sa.Column("seq", sa.BigInteger(), nullable=False),
        sa.Column("c1", sa.Integer(), nullable=True),
        sa.Column("c2", sa.Integer(), nullable=True),
        sa.Column("c3", sa.Integer(), nullable=True),
        sa.Column("c4", sa.Integer(), nullable=True),
        sa.Column("c5", sa.Integer(), nullable=True),
        sa.Column("c6", sa.Integer(), nullable=True),
        sa.Column("c7", sa.Integer(), nullable=True),
        sa.Column("c8", sa.Integer(), nullable=True),
        sa.Column("n1", sa.Float(), nullable=True),
        sa.Column("n2", sa.Float(), nullable=True),
        sa.Column("n3", sa.Float(), nullable=True),
        sa.Column("n4", sa.Float(), nullable=True),
        sa.Column("n5", sa.Float(), nullable=True),
        sa.Column("n6", sa.Float(), nullable=True),
        sa.Column("n7", sa.Float(), nullable=True),
        sa.Column("n8", sa.Float(), nullable=True),
        sa.Column("cmd_fx", sa.Float(), nullable=True),
        sa.Column("cmd_fy", sa.Float(), nullable=True),
        sa.Column("cmd_fz", sa.Float(), nullable=True),
        sa.Column("cmd_m", sa.Float(), nullable=True),
        sa.Column("tool_x", sa.Float(), nullable=True),
        sa.Column("tool_y", sa.Float(), nullable=True),
        sa.Column("tool_z", sa.Float(), nullable=True),
        sa.Column("tool_yaw", sa.Float(), nullable=True),
        sa.Column("j1", sa.Float(), nullable=True),
        sa.Column("j2", sa.Float(), nullable=True),
        sa.Column("j3", sa.Float(), nullable=True),
        sa.Column("j4", sa.Float(), nullable=True),
        sa.Column("j5", sa.Float(), nullable=True),
        sa.Column("j6", sa.Float(), nullable=True),
        sa.ForeignKeyConstraint(
            ["capture_id"],
            ["calibration_captures.id"],
            name=op.f("fk_samples_capture_id_calibration_captures"),
        ),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name=op.f("fk_samples_trial_id_trials")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_samples")),
    )
    op.create_index("ix_samples_capture_id_t_ns", "samples", ["capture_id", "t_ns"], unique=False)
    op.create_index("ix_samples_trial_id_t_ns", "samples", ["trial_id", "t_ns"], unique=False)
    _create_audit_triggers()


def downgrade() -> None:
    _drop_audit_triggers()
    op.drop_index("ix_samples_trial_id_t_ns", table_name="samples")
    op.drop_index("ix_samples_capture_id_t_ns", table_name="samples")

    op.drop_table("samples")
    op.drop_index("ix_events_trial_id_t_ns", table_name="events")
    op.drop_index(op.f("ix_events_subject_id"), table_name="events")

    op.drop_table("events")
    op.drop_index(op.f("ix_breaks_subject_id"), table_name="breaks")
    op.drop_table("breaks")
    op.drop_index("uq_trials_one_running", table_name="trials")
    op.drop_index(op.f("ix_trials_subject_id"), table_name="trials")

    op.drop_table("trials")
    op.drop_index(op.f("ix_mapping_accuracy_model_id"), table_name="mapping_accuracy")

    op.drop_table("mapping_accuracy")
    op.drop_index(op.f("ix_calibration_captures_subject_id"), table_name="calibration_captures")

    op.drop_table("calibration_captures")
    op.drop_index(op.f("ix_sessions_subject_id"), table_name="sessions")

    op.drop_table("sessions")
    op.drop_table("schedules")
    op.drop_index(op.f("ix_questionnaire_answers_subject_id"), table_name="questionnaire_answers")

    op.drop_table("questionnaire_answers")
    op.drop_index(op.f("ix_mapping_models_subject_id"), table_name="mapping_models")

    op.drop_table("mapping_models")
    op.drop_table("dominant_leg_results")
    op.drop_index(op.f("ix_subjects_study_id"), table_name="subjects")

    op.drop_table("subjects")
    op.drop_table("studies")
    op.drop_table("audit_log")
