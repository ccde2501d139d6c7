"""Samples in blocks: ``samples`` (a row per tick) becomes ``sample_blocks`` (a row per ~100 ms).

Revision ID: 0005
Revises: 0003
Create Date: 2026-12-15 18:40:00+00:00

Upgrade: every ``samples`` row is read in id order, a page at a time (keyset pages: memory stays flat
however big the study), and consecutive rows of the same trial or capture become one block of at most
``_BLOCK_SAMPLES`` samples spanning at most ``_BLOCK_NS``. Floats are kept at float64, so every value
reads back exactly as it was; then ``samples`` is dropped. Downgrade writes every block back as rows
(block order, then the order within the block), then drops ``sample_blocks``.

The codec is app/db/blocks.py (versioned payloads: what it writes today it reads in every later version).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

from app.db.blocks import SAMPLE_FIELDS, block_row, columns_from_rows, decode_block

revision: str = "0005"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_BLOCK_SAMPLES = 100  # 100 ms at the 1 kHz tick, like the recorder's blocks
_BLOCK_NS = 100_000_000
_PAGE = 5_000  # rows per read, and per insert on the way down
_INTS = ("buttons_mask", "speed_level", *(f"c{i}" for i in range(1, 9)))


def _samples_columns() -> list[sa.Column[Any]]:
    """The 0003 ``samples`` columns (same names and types; the downgrade writes them in SAMPLE_FIELDS order)."""
    columns: list[sa.Column[Any]] = [
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), autoincrement=True, nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=True), sa.Column("capture_id", sa.Integer(), nullable=True),
        sa.Column("t_ns", sa.BigInteger(), nullable=False), sa.Column("seq", sa.BigInteger(), nullable=False),
    ]
    for name in SAMPLE_FIELDS[2:]:
        columns.append(sa.Column(name, sa.Integer() if name in _INTS else sa.Float(), nullable=True))
    return columns


def _samples_table() -> sa.Table:
    return sa.Table("samples", sa.MetaData(), *_samples_columns())


def _blocks_table() -> sa.Table:
    return sa.Table(
        "sample_blocks", sa.MetaData(),
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), primary_key=True, autoincrement=True),
        sa.Column("trial_id", sa.Integer()), sa.Column("capture_id", sa.Integer()),
        sa.Column("t0_ns", sa.BigInteger()), sa.Column("t1_ns", sa.BigInteger()), sa.Column("n", sa.Integer()),
        sa.Column("data", sa.LargeBinary()),
    )


def _row_pages(connection: sa.Connection, table: sa.Table) -> Iterator[list[sa.Row[Any]]]:
    """``samples`` rows in id order, ``_PAGE`` at a time (keyset: no OFFSET, no server cursor)."""
    columns = [table.c.trial_id, table.c.capture_id, *(table.c[name] for name in SAMPLE_FIELDS)]
    last = None
    while True:
        query = sa.select(table.c.id, *columns).order_by(table.c.id).limit(_PAGE)
        if last is not None:
            query = query.where(table.c.id > last)
        page = connection.execute(query).all()
        if not page:
            return
        last = page[-1][0]
        yield page


def upgrade() -> None:
    op.create_table(
        "sample_blocks",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), autoincrement=True, nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=True),
        sa.Column("capture_id", sa.Integer(), nullable=True),
        sa.Column("t0_ns", sa.BigInteger(), nullable=False),
        sa.Column("t1_ns", sa.BigInteger(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.CheckConstraint("n > 0 AND t1_ns >= t0_ns", name=op.f("ck_sample_blocks_span")),
        sa.ForeignKeyConstraint(["capture_id"], ["calibration_captures.id"],
                                name=op.f("fk_sample_blocks_capture_id_calibration_captures")),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name=op.f("fk_sample_blocks_trial_id_trials")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sample_blocks")),
    )
    op.create_index("ix_sample_blocks_trial_id_t0_ns", "sample_blocks", ["trial_id", "t0_ns"], unique=False)
    op.create_index("ix_sample_blocks_capture_id_t0_ns", "sample_blocks", ["capture_id", "t0_ns"], unique=False)

    connection = op.get_bind()
    samples, blocks = _samples_table(), _blocks_table()
    pending: list[sa.Row[Any]] = []
    key: tuple[Any, Any] | None = None

    def write() -> None:
        if pending:
            values = [row[3:] for row in pending]  # id, trial_id, capture_id, then SAMPLE_FIELDS
            connection.execute(blocks.insert(), [block_row(columns_from_rows(values), trial_id=key[0],
                                                           capture_id=key[1], float_width=8)])
            pending.clear()

    for page in _row_pages(connection, samples):
        for row in page:
            row_key = (row[1], row[2])
            if pending and (row_key != key or len(pending) >= _BLOCK_SAMPLES
                            or abs(row[3] - pending[0][3]) > _BLOCK_NS):
                write()
            key = row_key
            pending.append(row)
    write()
    op.drop_index("ix_samples_trial_id_t_ns", table_name="samples")
    op.drop_index("ix_samples_capture_id_t_ns", table_name="samples")
    op.drop_table("samples")


def downgrade() -> None:
    op.create_table(
        "samples", *_samples_columns(),
        sa.ForeignKeyConstraint(["capture_id"], ["calibration_captures.id"],
                                name=op.f("fk_samples_capture_id_calibration_captures")),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], name=op.f("fk_samples_trial_id_trials")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_samples")),
    )
    table = _samples_table()
    op.create_index("ix_samples_capture_id_t_ns", "samples", ["capture_id", "t_ns"], unique=False)
    op.create_index("ix_samples_trial_id_t_ns", "samples", ["trial_id", "t_ns"], unique=False)
    connection = op.get_bind()
    blocks = _blocks_table()
    last = None
    while True:
        query = sa.select(blocks.c.id, blocks.c.trial_id, blocks.c.capture_id, blocks.c.data).order_by(
            blocks.c.id).limit(50)
        if last is not None:
            query = query.where(blocks.c.id > last)
        page = connection.execute(query).all()
        if not page:
            break
        last = page[-1][0]
        rows: list[dict[str, Any]] = []
        for _id, trial_id, capture_id, data in page:
            for sample in decode_block(data):
                row: dict[str, Any] = {"trial_id": trial_id, "capture_id": capture_id}
                for name in SAMPLE_FIELDS:
                    value = sample[name].item()
                    if name in _INTS:
                        value = None if value != value else int(value)
                    elif name not in ("t_ns", "seq") and value != value:
                        value = None
                    row[name] = value
                rows.append(row)
        connection.execute(table.insert(), rows)
    op.drop_index("ix_sample_blocks_trial_id_t0_ns", table_name="sample_blocks")
    op.drop_index("ix_sample_blocks_capture_id_t0_ns", table_name="sample_blocks")
    op.drop_table("sample_blocks")
