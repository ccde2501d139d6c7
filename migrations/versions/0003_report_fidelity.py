"""Report fidelity: which data an accuracy row was scored on, the rate a model was fitted at, a trial's foot.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 17:40:00+00:00

- ``mapping_accuracy.evaluation`` (held_out | diagonal_test | training): the report's accuracy is measured
  on data the model was not fitted on (4.2, Fig. 30); rows stored before this revision scored the model on
  its own fitting data, so they become "training". The unique key becomes (model, evaluation, direction).
- ``mapping_models.rate_hz``: the rate the captures were decimated to for fitting and scoring (report:
  50 Hz); NULL for older models, which used the recorded rate.
- ``trials.foot``: the foot on the interface (A3.1: the dominant leg).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_FOOT_CHECK = "foot IS NULL OR foot IN ('left', 'right')"
_EVALUATION_CHECK = "evaluation IN ('held_out', 'diagonal_test', 'training')"


def upgrade() -> None:
    # mapping_models is the parent of mapping_accuracy: the column is added in place, never by a rebuild.
    op.add_column("mapping_models", sa.Column("rate_hz", sa.Float(), nullable=True))
    # mapping_accuracy has no children: on SQLite the batch may rebuild it without touching other tables.
    with op.batch_alter_table("mapping_accuracy") as batch:
        batch.add_column(sa.Column("evaluation", sa.String(length=14), nullable=False,
                                   server_default="training"))
        batch.drop_constraint("uq_mapping_accuracy_model_id_direction", type_="unique")
        batch.create_unique_constraint("uq_mapping_accuracy_model_id_evaluation_direction",
                                       ["model_id", "evaluation", "direction"])
        batch.create_check_constraint("ck_mapping_accuracy_evaluation", _EVALUATION_CHECK)
    # trials is the parent of samples and events: never rebuilt, so the column and its CHECK are added in
    # place (SQLite's ADD COLUMN takes a column CHECK; PostgreSQL adds the constraint after).
    if op.get_bind().dialect.name == "sqlite":
        op.execute(f"ALTER TABLE trials ADD COLUMN foot VARCHAR(5) CONSTRAINT ck_trials_foot CHECK ({_FOOT_CHECK})")
    else:
        op.add_column("trials", sa.Column("foot", sa.String(length=5), nullable=True))
        op.create_check_constraint("ck_trials_foot", "trials", _FOOT_CHECK)


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        op.execute("ALTER TABLE trials DROP COLUMN foot")
    else:
        op.drop_constraint("ck_trials_foot", "trials", type_="check")
        op.drop_column("trials", "foot")
    # Only the report's held-out rows and the diagonal test would collide on the old key: keep one row per
    # (model, direction), the held-out one where there is one (then diagonal test, then training).
    op.execute(
        "DELETE FROM mapping_accuracy WHERE id NOT IN (SELECT id FROM (SELECT id, ROW_NUMBER() OVER ("
        "PARTITION BY model_id, direction ORDER BY CASE evaluation WHEN 'held_out' THEN 0 "
        "WHEN 'diagonal_test' THEN 1 ELSE 2 END, id) AS n FROM mapping_accuracy) AS ranked WHERE n = 1)"
    )
    with op.batch_alter_table("mapping_accuracy") as batch:
        batch.drop_constraint("ck_mapping_accuracy_evaluation", type_="check")
        batch.drop_constraint("uq_mapping_accuracy_model_id_evaluation_direction", type_="unique")
        batch.create_unique_constraint("uq_mapping_accuracy_model_id_direction", ["model_id", "direction"])
        batch.drop_column("evaluation")
    if op.get_bind().dialect.name == "sqlite":
        op.execute("ALTER TABLE mapping_models DROP COLUMN rate_hz")  # in place (SQLite >= 3.35)
    else:
        op.drop_column("mapping_models", "rate_hz")
