"""Records that keep everything A3 measures: layout, both wrong-movement counts, per-tick input and
command, the events' task clock, and the audit log's hash chain.

- trials: ``wire_path``, ``start_plate``, ``finish_plate``, ``tool`` (the layout) and ``sim_wrong_hits``
  (the simulation's count, beside the conductor's ``wrong_movements``); ``tool`` is filled from the task
  for existing rows (peg: pin, wire: ring), the rest stays empty (it was never recorded);
- events: ``task_clock_s``;
- samples: ``cmd_fx..cmd_m`` held the mapped signal, so they are renamed ``signal_fx..signal_m``; new
  ``buttons_mask``, ``speed_level`` (button input) and ``cmd_vx..cmd_wz`` (the gated velocity command);
- audit_log: ``prev_hash``, ``hash``, chained over the existing rows in id order, and the ``audit_chain``
  head. The append-only triggers are dropped for the back-fill and created again.

Downgrade removes what upgrade added (the new columns' values are lost) and renames the signal
columns back.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15 17:50:00+00:00
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_SIGNALS = (("cmd_fx", "signal_fx"), ("cmd_fy", "signal_fy"), ("cmd_fz", "signal_fz"), ("cmd_m", "signal_m"))
_NEW_SAMPLE_FLOATS = ("cmd_vx", "cmd_vy", "cmd_vz", "cmd_wz")
_NEW_SAMPLE_INTS = ("buttons_mask", "speed_level")
_TRIAL_COLUMNS = (
    ("wire_path", sa.String(length=40)), ("start_plate", sa.String(length=1)),
    ("finish_plate", sa.String(length=1)), ("tool", sa.String(length=8)), ("sim_wrong_hits", sa.Integer()),
)
_GENESIS = "0" * 64

# The 0001 triggers, repeated here: a migration must not import another one's module.
_SQLITE_TRIGGERS = (
    "CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
    "CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
)
_POSTGRES_TRIGGERS = (
    "CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log "
    "FOR EACH ROW EXECUTE FUNCTION audit_log_refuse_change()",
    "CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log "
    "FOR EACH ROW EXECUTE FUNCTION audit_log_refuse_change()",
)


def _drop_triggers() -> None:
    on = " ON audit_log" if op.get_bind().dialect.name == "postgresql" else ""
    op.execute(f"DROP TRIGGER IF EXISTS audit_log_no_update{on}")
    op.execute(f"DROP TRIGGER IF EXISTS audit_log_no_delete{on}")


def _create_triggers() -> None:
    dialect = op.get_bind().dialect.name
    for statement in {"sqlite": _SQLITE_TRIGGERS, "postgresql": _POSTGRES_TRIGGERS}.get(dialect, ()):
        op.execute(statement)


def _digest(prev: str, row: sa.Row) -> str:
    """app.db.models.audit_digest, frozen as of this revision (the stored hashes must not move)."""
    at = row.at
    if isinstance(at, str):  # SQLite hands back its text form
        at = dt.datetime.fromisoformat(at)
    at = at.replace(tzinfo=dt.UTC) if at.tzinfo is None else at.astimezone(dt.UTC)
    stamp = at.strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    body = [prev, stamp, row.who, row.action, row.table_name, row.row_id, row.field, row.old_value,
            row.new_value, row.reason]
    return hashlib.sha256(json.dumps(body, ensure_ascii=False, separators=(",", ":")).encode()).hexdigest()


def upgrade() -> None:
    for name, type_ in _TRIAL_COLUMNS:
        op.add_column("trials", sa.Column(name, type_, nullable=True))
    op.execute("UPDATE trials SET tool = CASE task WHEN 'peg' THEN 'pin' WHEN 'wire' THEN 'ring' END")
    op.add_column("events", sa.Column("task_clock_s", sa.Float(), nullable=True))
    for old, new in _SIGNALS:
        op.execute(f"ALTER TABLE samples RENAME COLUMN {old} TO {new}")
    for name in _NEW_SAMPLE_INTS:
        op.add_column("samples", sa.Column(name, sa.Integer(), nullable=True))
    for name in _NEW_SAMPLE_FLOATS:
        op.add_column("samples", sa.Column(name, sa.Float(), nullable=True))

    op.add_column("audit_log", sa.Column("prev_hash", sa.String(length=64), nullable=True))
    op.add_column("audit_log", sa.Column("hash", sa.String(length=64), nullable=True))
    chain = op.create_table(
        "audit_chain",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("rows", sa.Integer(), nullable=False),
        sa.Column("last_hash", sa.String(length=64), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_chain")),
    )
    bind = op.get_bind()
    _drop_triggers()
    rows = bind.execute(sa.text(
        "SELECT id, at, who, action, table_name, row_id, field, old_value, new_value, reason "
        "FROM audit_log ORDER BY id")).all()
    prev = _GENESIS
    for row in rows:
        digest = _digest(prev, row)
        bind.execute(sa.text("UPDATE audit_log SET prev_hash = :p, hash = :h WHERE id = :id"),
                     {"p": prev, "h": digest, "id": row.id})
        prev = digest
    _create_triggers()
    op.bulk_insert(chain, [{"id": 1, "rows": len(rows), "last_hash": prev}])


def downgrade() -> None:
    op.drop_table("audit_chain")
    _drop_triggers()
    op.drop_column("audit_log", "hash")
    op.drop_column("audit_log", "prev_hash")
    _create_triggers()
    for name in (*_NEW_SAMPLE_FLOATS, *_NEW_SAMPLE_INTS):
        op.drop_column("samples", name)
    for old, new in _SIGNALS:
        op.execute(f"ALTER TABLE samples RENAME COLUMN {new} TO {old}")
    op.drop_column("events", "task_clock_s")
    for name, _type in reversed(_TRIAL_COLUMNS):
        op.drop_column("trials", name)
