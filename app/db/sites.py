"""Which site a station writes for, and the start-up check that a shared database names every site.

Why: several stations (one per lab) may run one study on one PostgreSQL database (docs/MULTISITE.md).
Their records say which site wrote them (the ``site`` columns), and every default that means "here" (the
running trial, the running capture, the recovery of trials a crash left running) is per site. A station
that starts without STATION_SITE on a database other sites write to would read and write as the
single-station "local" site beside them, so it is refused with a message instead.
"""

from __future__ import annotations

import logging

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import LOCAL_SITE, AuditLog, Subject, Trial, session_site

logger = logging.getLogger(__name__)


class SiteSettingError(RuntimeError):
    """The station's STATION_SITE does not fit the database it opens."""


def named_sites(session: Session) -> list[str]:
    """The sites other than "local" that have written to this database, sorted."""
    found: set[str] = set()
    for model in (Subject, Trial, AuditLog):
        found.update(session.scalars(select(model.site).where(model.site != LOCAL_SITE).distinct()))
    return sorted(found)


def check_site(session_factory: sessionmaker[Session]) -> str:
    """The station's site, after checking that the database allows it; raises SiteSettingError."""
    with session_factory() as session:
        site = session_site(session)
        if site == LOCAL_SITE:
            others = named_sites(session)
            if others:
                raise SiteSettingError(
                    f"this database is shared by the sites {', '.join(others)}: set STATION_SITE to this "
                    "station's site (docs/MULTISITE.md); a station without one would take the others' "
                    "running trials for its own")
        else:
            logger.info("station site %s", site)
    return site
