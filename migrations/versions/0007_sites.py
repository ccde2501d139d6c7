"""Sites: several stations (one per lab) running one study on a shared PostgreSQL database.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-15 20:45:00+00:00

- ``site`` (the writing station's STATION_SITE, "local" for a single station and for every row before
  this revision) on subjects, schedules, sessions, calibration_captures, trials, events and audit_log,
  indexed: "the running trial" and the per-site export filter by it.
- Plain ADD COLUMN with a server default, no table rebuild: audit_log keeps its append-only triggers on
  SQLite (a batch rebuild would drop them) and no audit row is updated.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ("subjects", "schedules", "sessions", "calibration_captures", "trials", "events", "audit_log")


def upgrade() -> None:
    for table in TABLES:
        op.add_column(table, sa.Column("site", sa.String(length=40), server_default="local", nullable=False))
        op.create_index(op.f(f"ix_{table}_site"), table, ["site"])


def downgrade() -> None:
    for table in reversed(TABLES):
        op.drop_index(op.f(f"ix_{table}_site"), table_name=table)
        if op.get_bind().dialect.name == "sqlite":
            # SQLite >= 3.35 drops a column in place (no rebuild, so audit_log keeps its triggers)
            op.execute(f"ALTER TABLE {table} DROP COLUMN site")
        else:
            op.drop_column(table, "site")
