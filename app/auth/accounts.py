"""Accounts, passwords, API tokens, session cookies and the first start's one-time link: pure records work.

Why apart from the routes: the command line (``python -m app users``), the sign-in page, the admin page and
the request guard all create and check the same things, and each is a few lines over these functions.

- Passwords: argon2id (argon2-cffi's defaults, memory-hard), never stored in clear.
- API tokens and the one-time link: random, shown once, stored as SHA-256 (they are long random strings,
  so a fast hash is enough and lets every request be checked without a slow hash).
- Sessions: an itsdangerous-signed, timestamped cookie naming the account id; the account is read again on
  every request, so a disabled account is out at once.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import logging
import re
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from itsdangerous import BadSignature, URLSafeTimedSerializer
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.auth.rights import ROLES, SCREEN_ROLE, ActorRole, Role
from app.db.models import Account, ApiToken, ScreenPass, SignInLink, Subject, WebSession, audit, utcnow

log = logging.getLogger(__name__)

SESSION_COOKIE = "station_session"
SCREEN_COOKIE = "station_screen"  # a screen pass's key, signed like the session cookie
TOKEN_USE_RESOLUTION = dt.timedelta(minutes=1)  # a token's last use is written at most this often
TOKEN_PREFIX = "stn_"
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9._-]{0,59}$")
MIN_PASSWORD = 8
FIRST_LINK_HOURS = 24.0

_hasher = PasswordHasher()
_HASHING = threading.Lock()  # one password hash at a time, whoever signs in


class AccountError(ValueError):
    """A refused account operation, with a message for the person who asked."""


@dataclass(frozen=True)
class Actor:
    """Who makes a request: the account's name (the audit's "who"), role and how they signed in. A
    screen pass (``via="screen"``, role ``subject``) has no account: ``subject_id`` is the one it serves."""

    account_id: int | None
    name: str
    role: ActorRole
    via: str  # "session", "token" or "screen"
    subject_id: int | None = None


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def check_name(name: str) -> str:
    name = name.strip().lower()
    if not NAME_RE.fullmatch(name):
        raise AccountError("an account name is 1-60 characters: lower-case letters, digits, '.', '_' or '-', "
                           "starting with a letter or digit")
    return name


def check_role(role: str) -> Role:
    if role not in ROLES:
        raise AccountError(f"unknown role {role!r}; one of {', '.join(ROLES)}")
    return role


def check_password(password: str) -> str:
    if len(password) < MIN_PASSWORD:
        raise AccountError(f"a password needs at least {MIN_PASSWORD} characters")
    return password


def create_account(db: Session, *, name: str, role: str, password: str | None) -> Account:
    """A new account (password None: tokens only). Raises AccountError on a bad or taken name."""
    name, role = check_name(name), check_role(role)
    if db.scalars(select(Account).where(Account.name == name)).first() is not None:
        raise AccountError(f"an account named {name!r} exists already")
    row = Account(name=name, role=role,
                  password_hash=_hasher.hash(check_password(password)) if password is not None else None)
    db.add(row)
    db.flush()
    return row


def find_account(db: Session, name: str) -> Account:
    row = db.scalars(select(Account).where(Account.name == name.strip().lower())).first()
    if row is None:
        raise AccountError(f"no account named {name!r}")
    return row


def count_accounts(db: Session) -> int:
    return db.scalar(select(func.count()).select_from(Account)) or 0


def set_password(db: Session, account: Account, password: str) -> None:
    """A new password; every page sign-in of the account ends (whoever knew the old one is out)."""
    account.password_hash = _hasher.hash(check_password(password))
    end_sessions(db, account, why="password changed")


def set_disabled(db: Session, account: Account, disabled: bool) -> None:
    """Disable (every sign-in ends, every token is revoked, for good) or enable again (nothing comes
    back: sign in anew, make new tokens)."""
    account.disabled = disabled
    if disabled:
        end_sessions(db, account, why="account disabled")
        revoke_tokens(db, account)


def open_session(db: Session, account: Account, *, hours: float) -> str:
    """A new page sign-in of ``account``: its key, for the cookie (kept here as its hash)."""
    key = secrets.token_urlsafe(32)
    now = utcnow()
    db.add(WebSession(account_id=account.id, key_sha256=sha256(key), created_at=now,
                      expires_at=now + dt.timedelta(hours=hours)))
    db.flush()
    return key


def end_session(db: Session, key: str, *, why: str) -> None:
    db.execute(update(WebSession).where(WebSession.key_sha256 == sha256(key), WebSession.ended_at.is_(None))
               .values(ended_at=utcnow(), ended_why=why))


def end_sessions(db: Session, account: Account, *, why: str) -> None:
    db.execute(update(WebSession).where(WebSession.account_id == account.id, WebSession.ended_at.is_(None))
               .values(ended_at=utcnow(), ended_why=why))


def actor_of_session(db: Session, key: str) -> Actor | None:
    """The account of a page sign-in that has not ended, not expired, of an enabled account."""
    row = db.execute(select(Account, WebSession).join(WebSession, WebSession.account_id == Account.id)
                     .where(WebSession.key_sha256 == sha256(key))).first()
    if row is None:
        return None
    account, session = row
    if account.disabled or session.ended_at is not None or session.expires_at <= utcnow():
        return None
    return Actor(account.id, account.name, cast(Role, account.role), "session")  # role: CHECKed in the table


SCREEN_PASS_HOURS = 12.0  # a study day; the experimenter ends it sooner


def open_screen_pass(db: Session, subject: Subject, *, who: str) -> tuple[ScreenPass, str]:
    """A new screen pass for ``subject``'s monitor and its one-time link code (kept here as its hash); it
    replaces the subject's earlier one (one monitor per subject). Audited and committed."""
    _end_screen_passes(db, subject.id, who=who, why="replaced by a new screen pass")
    code = secrets.token_urlsafe(24)
    now = utcnow()
    row = ScreenPass(subject_id=subject.id, link_sha256=sha256(code), created_by=who, created_at=now,
                     expires_at=now + dt.timedelta(hours=SCREEN_PASS_HOURS))
    db.add(row)
    db.flush()
    audit(db, who=who, action="create", table_name="screen_passes", row_id=row.id, new_value=f"subject {subject.code}")
    db.commit()
    return row, code


def open_screen_link(db: Session, code: str, *, where: str) -> tuple[ScreenPass, str] | None:
    """The link opened on the monitor (from the address ``where``): once only, before it expires or ends.
    The pass and its cookie key; audited and committed."""
    row = db.scalars(select(ScreenPass).where(ScreenPass.link_sha256 == sha256(code))).first()
    if row is None or row.opened_at is not None or row.ended_at is not None or row.expires_at <= utcnow():
        return None
    key = secrets.token_urlsafe(32)
    row.key_sha256, row.opened_at = sha256(key), utcnow()
    audit(db, who=row.created_by, action="update", table_name="screen_passes", row_id=row.id, field="opened_at",
          new_value=row.opened_at.isoformat(), reason=f"opened from {where}")
    db.commit()
    return row, key


def end_screen_passes(db: Session, subject_id: int, *, who: str, why: str) -> list[int]:
    """End every open screen pass of the subject, audited and committed; the ids ended now."""
    ended = _end_screen_passes(db, subject_id, who=who, why=why)
    db.commit()
    return ended


def _end_screen_passes(db: Session, subject_id: int, *, who: str, why: str) -> list[int]:
    rows = list(db.scalars(select(ScreenPass).where(ScreenPass.subject_id == subject_id,
                                                    ScreenPass.ended_at.is_(None))))
    for row in rows:
        row.ended_at, row.ended_why = utcnow(), why
        audit(db, who=who, action="update", table_name="screen_passes", row_id=row.id, field="ended_at",
              new_value=row.ended_at.isoformat(), reason=why)
    return [row.id for row in rows]


def actor_of_screen(db: Session, key: str) -> Actor | None:
    """The subject screen a pass's cookie key signs in, while the pass has not ended or expired."""
    row = db.execute(select(ScreenPass, Subject.code).join(Subject, Subject.id == ScreenPass.subject_id)
                     .where(ScreenPass.key_sha256 == sha256(key))).first()
    if row is None:
        return None
    pass_, code = row
    if pass_.ended_at is not None or pass_.expires_at <= utcnow():
        return None
    return Actor(None, f"screen-{code}"[:60], SCREEN_ROLE, "screen", subject_id=pass_.subject_id)


def verify_password(db: Session, name: str, password: str) -> Account | None:
    """The account when the name and password match and it is enabled; None otherwise (never says which).

    One password is hashed at a time (`_HASHING`): argon2 takes a core for tens of milliseconds, and eight
    sign-ins at once took both cores from the e-stop (its median 30 → 231 ms)."""
    row = db.scalars(select(Account).where(Account.name == name.strip().lower())).first()
    with _HASHING:
        if row is None or row.disabled or not row.password_hash:
            _hasher.hash(password or "x")  # same cost either way: no timing hint that the name exists
            return None
        try:
            _hasher.verify(row.password_hash, password)
        except (VerificationError, InvalidHashError):
            return None
        if _hasher.check_needs_rehash(row.password_hash):
            row.password_hash = _hasher.hash(password)
    row.last_sign_in_at = utcnow()
    return row


def new_token(db: Session, account: Account) -> str:
    """A new API token of ``account``; returned once, stored as its hash."""
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    db.add(ApiToken(account_id=account.id, token_sha256=sha256(token)))
    db.flush()
    return token


def actor_of_token(db: Session, token: str) -> Actor | None:
    """The account of a token that is not revoked, of an enabled account (reads only: `note_token_use`
    writes its last use, off the request)."""
    row = db.execute(select(Account, ApiToken).join(ApiToken, ApiToken.account_id == Account.id)
                     .where(ApiToken.token_sha256 == sha256(token.strip()))).first()
    if row is None:
        return None
    account, tok = row
    if account.disabled or tok.revoked:
        return None
    return Actor(account.id, account.name, cast(Role, account.role), "token")  # role: CHECKed in the table


def note_token_use(db: Session, token: str) -> None:
    """The token's last use is now (to the minute: a token used again within it is not written again)."""
    now = utcnow()
    db.execute(update(ApiToken).where(ApiToken.token_sha256 == sha256(token.strip()),
                                      (ApiToken.last_used_at.is_(None))
                                      | (ApiToken.last_used_at < now - TOKEN_USE_RESOLUTION))
               .values(last_used_at=now))


def tokens_of(db: Session, account: Account) -> list[ApiToken]:
    return list(db.scalars(select(ApiToken).where(ApiToken.account_id == account.id).order_by(ApiToken.id)))


def revoke_tokens(db: Session, account: Account, token_id: int | None = None) -> list[int]:
    """Revoke one token of ``account`` (by id) or all of them; the ids revoked now (already revoked:
    none). An unknown id of this account is an AccountError."""
    rows = tokens_of(db, account)
    if token_id is not None:
        rows = [t for t in rows if t.id == token_id]
        if not rows:
            raise AccountError(f"{account.name} has no token {token_id}")
    revoked = [t.id for t in rows if not t.revoked]
    for t in rows:
        t.revoked = True
    return revoked


class Sessions:
    """Signs and reads the session cookie's value: the key of a `WebSession` row (`open_session`), with
    the time it was signed. The signature keeps forged and stale cookies from costing a database read;
    the row decides whether the sign-in still holds."""

    def __init__(self, secret: str, *, max_age_s: float) -> None:
        self._serializer = URLSafeTimedSerializer(secret, salt="station-session")
        self.max_age_s = max_age_s

    def dumps(self, key: str) -> str:
        return self._serializer.dumps({"k": key})

    def loads(self, value: str) -> str | None:
        try:
            # itsdangerous compares max_age with the age in seconds, so a float works; its hints say int
            data = self._serializer.loads(value, max_age=self.max_age_s)  # type: ignore[arg-type]  # float ok
        except BadSignature:  # also SignatureExpired
            return None
        key = data.get("k") if isinstance(data, dict) else None
        return key if isinstance(key, str) else None  # a cookie of before (an account id): signs no one in


def load_or_create_secret(path: Path) -> str:
    """The station's signing key, kept in ``path`` (owner-only) so sign-ins survive a restart."""
    if path.is_file():
        secret = path.read_text().strip()
        if len(secret) >= 32:
            return secret
        log.warning("%s is too short to be a signing key: writing a new one", path)
    secret = secrets.token_urlsafe(48)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.touch(mode=0o600, exist_ok=True)
    path.chmod(0o600)
    path.write_text(secret + "\n")
    return secret


def new_first_link(db: Session) -> str | None:
    """When there is no account: a new one-time token for creating the first admin (earlier unused links
    stop working). None when accounts exist."""
    if count_accounts(db):
        return None
    now = utcnow()
    for old in db.scalars(select(SignInLink).where(SignInLink.used_at.is_(None))):
        old.used_at = now  # superseded: only the link in the newest log works
    token = secrets.token_urlsafe(32)
    db.add(SignInLink(token_sha256=sha256(token), expires_at=now + dt.timedelta(hours=FIRST_LINK_HOURS)))
    db.flush()
    return token


def first_link_valid(db: Session, token: str) -> SignInLink | None:
    row = db.scalars(select(SignInLink).where(SignInLink.token_sha256 == sha256(token))).first()
    if row is None or row.used_at is not None or row.expires_at < utcnow() or count_accounts(db):
        return None
    return row
