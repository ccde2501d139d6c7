"""Sign-in and roles: accounts, the one table of rights, the request guard, and `python -m app users`.

``install(app, settings)`` wires it into an app: the Guard middleware (Host, Origin, CSRF), the
session signer and the sign-in throttle; each router carries ``app.auth.deps.Authorized`` (the rights check) itself.
"""

from __future__ import annotations

import logging

from fastapi import FastAPI

from app.auth.accounts import Sessions, load_or_create_secret
from app.auth.guard import Guard
from app.auth.throttle import SignInThrottle
from app.settings import Settings

log = logging.getLogger(__name__)


def install(app: FastAPI, settings: Settings) -> None:
    """Add the guard and the session signer to ``app`` (before it starts)."""
    secret = (settings.secret_key.get_secret_value() if settings.secret_key
              else load_or_create_secret(settings.data_dir / "secret_key"))
    app.state.sessions = Sessions(secret, max_age_s=settings.session_hours * 3600)
    app.state.sign_in_throttle = SignInThrottle()
    app.add_middleware(Guard, hosts=settings.hosts, secret=secret)
