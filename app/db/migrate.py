"""Programmatic Alembic and the start-up recovery of trials a crash left running.

Why here: ``make run`` upgrades the database on start (the lead's lifespan calls
:func:`upgrade_to_head`), from any working directory, so the migration files are found relative to this
package, not the cwd. A process that dies mid-trial leaves that trial ``running``; on the next start
:func:`mark_interrupted_trials` turns it into ``interrupted`` with the reason and an audit entry, so the
record says what happened instead of pretending the trial is still going.
"""

from __future__ import annotations

import logging
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import records
from app.db.models import CalibrationCapture, Trial, audit, session_site, utcnow

logger = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
ALEMBIC_INI = REPO_ROOT / "alembic.ini"
MIGRATIONS_DIR = REPO_ROOT / "migrations"


def alembic_config(url: str) -> Config:
    """An Alembic Config for ``url`` that works from any cwd."""
    if not ALEMBIC_INI.is_file():
        raise FileNotFoundError(f"alembic.ini not found at {ALEMBIC_INI}")
    config = Config(str(ALEMBIC_INI))
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.attributes["url"] = url  # attributes, not set_main_option: no %-interpolation of passwords
    return config


# Any fixed 64-bit number: the key of the PostgreSQL advisory lock that one migration at a time holds.
MIGRATION_LOCK = 0x53544154494F4E  # "STATION"


def upgrade_to_head(url: str) -> None:
    """Bring the database at ``url`` to the newest schema (creates it when empty).

    On PostgreSQL under an advisory lock: stations of several sites starting at once on one database
    migrate one after the other (the second finds the schema at head) instead of racing on CREATE TABLE.
    """
    logger.info("migrating database to head")
    if not url.startswith("postgresql"):
        command.upgrade(alembic_config(url), "head")
        return
    from sqlalchemy import text

    from app.db.session import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as lock:
            lock.execute(text("SELECT pg_advisory_lock(:key)"), {"key": MIGRATION_LOCK})
            lock.commit()
            try:
                command.upgrade(alembic_config(url), "head")
            finally:
                lock.execute(text("SELECT pg_advisory_unlock(:key)"), {"key": MIGRATION_LOCK})
                lock.commit()
    finally:
        engine.dispose()


def downgrade_to_base(url: str) -> None:
    """Drop every table the migrations made (tests and a deliberate reset only)."""
    command.downgrade(alembic_config(url), "base")


def mark_interrupted_trials(session_factory: sessionmaker[Session], reason: str, *, who: str = "station") -> int:
    """Mark every trial (and calibration capture) this site left running as interrupted; returns the
    trial count. Only this site's: on a shared database another site's running trial is running."""
    now = utcnow()
    with session_factory() as session, session.begin():
        site = session_site(session)
        trials = session.scalars(select(Trial).where(Trial.status == "running", Trial.site == site)).all()
        for trial in trials:
            # what the run recorded live (wrong hits, collisions) is counted into the trial
            measures = records.measures_from_events(session, trial, status="interrupted")
            records.refresh_trial_summary(session, trial)
            if measures is not None:
                records.attach_run_measures(session, trial, measures, who=who)
            trial.status = "interrupted"
            trial.interrupted_reason = reason
            trial.ended_at = now
            audit(
                session, who=who, action="update", table_name="trials", row_id=trial.id, field="status",
                old_value="running", new_value="interrupted", reason=reason,
            )
        captures = session.scalars(select(CalibrationCapture).where(
            CalibrationCapture.status == "running", CalibrationCapture.site == site)).all()
        for capture in captures:
            capture.status = "interrupted"
            capture.ended_at = now
            audit(
                session, who=who, action="update", table_name="calibration_captures", row_id=capture.id,
                field="status", old_value="running", new_value="interrupted", reason=reason,
            )
    if trials:
        logger.warning("marked %d running trial(s) interrupted: %s", len(trials), reason)
    return len(trials)
