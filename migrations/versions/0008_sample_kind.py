"""Sample blocks say what their rows are: control ticks or device frames.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15 21:00:00+00:00

- ``sample_blocks.kind``: ``tick`` (one row per control tick) or ``frame`` (one row per device frame as
  the link received it). A recorded pedal run now keeps every pedal frame beside its ticks (issue 12: a
  late loop maps only the newest frame); captures were always frames and are marked so.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("sample_blocks") as batch:
        batch.add_column(sa.Column("kind", sa.String(length=5), nullable=False, server_default="tick"))
        batch.create_check_constraint("ck_sample_blocks_sample_kind", "kind IN ('tick', 'frame')")
    op.execute("UPDATE sample_blocks SET kind = 'frame' WHERE capture_id IS NOT NULL")


def downgrade() -> None:
    op.execute("DELETE FROM sample_blocks WHERE kind = 'frame' AND capture_id IS NULL")  # run frames had no place
    with op.batch_alter_table("sample_blocks") as batch:
        batch.drop_constraint("ck_sample_blocks_sample_kind", type_="check")
        batch.drop_column("kind")
