"""Checking the audit log's hash chain: which row, if any, was changed behind the station's back.

Why its own module: the station writes the chain (``app.db.models.audit``) and an auditor checks it,
from ``python -m app audit verify`` or a test, on a copy of the database if need be. Each row must hold
the hash of the row before it and the hash of its own content; the head (``audit_chain``) must count
every row and end on the last hash. The first row that breaks one of these is named, with the reason.

What it cannot see: someone who rewrites a row and recomputes every hash after it, and the head, leaves
a chain that verifies. Writing the head hash down outside the database (the lab book, a signed mail)
closes that gap: a later verify must end on a head that extends it.

Several stations on one database (multi-site, docs/MULTISITE.md) write one chain, not one per site:
every append locks the head row, so the chain is a single line in commit order whichever site wrote.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import AUDIT_GENESIS, AuditChain, AuditLog, audit_digest

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChainReport:
    """The outcome of a verification: ``ok``, how many rows were checked, the first broken row."""

    ok: bool
    rows: int
    head_hash: str | None
    broken_row_id: int | None = None
    problem: str | None = None

    def describe(self) -> str:
        if self.ok:
            return f"audit chain ok: {self.rows} rows, head {self.head_hash}"
        where = f"row {self.broken_row_id}" if self.broken_row_id is not None else "the chain head"
        return f"audit chain BROKEN at {where}: {self.problem} ({self.rows} rows checked)"


def verify_chain(session: Session, *, batch: int = 5_000) -> ChainReport:
    """Walk the audit log in id order and check every link; stops at the first broken one."""
    head = session.get(AuditChain, 1)
    prev = AUDIT_GENESIS
    n = 0
    last_id = 0
    while True:
        rows = session.scalars(select(AuditLog).where(AuditLog.id > last_id).order_by(AuditLog.id)
                               .limit(batch)).all()
        if not rows:
            break
        for row in rows:
            n += 1
            if row.prev_hash != prev:
                return ChainReport(False, n, None, row.id, "its prev_hash is not the previous row's hash "
                                   "(a row before it was removed or inserted)")
            expected = audit_digest(
                prev, at=row.at, who=row.who, action=row.action, table_name=row.table_name, row_id=row.row_id,
                field=row.field, old_value=row.old_value, new_value=row.new_value, reason=row.reason,
                site=row.site,
            )
            if row.hash != expected:
                return ChainReport(False, n, None, row.id, "its content does not match its hash (it was edited)")
            prev = row.hash
            last_id = row.id
        session.expunge_all()  # a long log is read in batches, not held in memory
    if head is None:
        return ChainReport(False, n, None, None, "the audit_chain head row is missing")
    if head.rows != n or head.last_hash != prev:
        return ChainReport(False, n, None, None, f"the head counts {head.rows} rows ending on "
                           f"{head.last_hash[:12]}..., the log has {n} ending on {prev[:12]}... "
                           "(rows at the end were removed)")
    return ChainReport(True, n, prev)
