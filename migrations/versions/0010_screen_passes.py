"""The subject's monitor signs in for one subject's screen only (issue 23, finding 7).

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-25 15:00:00+00:00

- ``screen_passes``: one row per subject-screen sign-in the console made: the one-time link's SHA-256,
  the cookie key's SHA-256 once the link was opened on the subject's monitor, who made it, when it expires,
  and when and why it ended (the experimenter ended it, or a new one replaced it).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "screen_passes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("link_sha256", sa.String(length=64), nullable=False),
        sa.Column("key_sha256", sa.String(length=64), nullable=True),
        sa.Column("created_by", sa.String(length=60), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("opened_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ended_why", sa.String(length=60), nullable=True),
        sa.ForeignKeyConstraint(["subject_id"], ["subjects.id"], name=op.f("fk_screen_passes_subject_id_subjects")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_screen_passes")),
        sa.UniqueConstraint("link_sha256", name=op.f("uq_screen_passes_link_sha256")),
        sa.UniqueConstraint("key_sha256", name=op.f("uq_screen_passes_key_sha256")),
    )
    op.create_index(op.f("ix_screen_passes_subject_id"), "screen_passes", ["subject_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_screen_passes_subject_id"), table_name="screen_passes")
    op.drop_table("screen_passes")
