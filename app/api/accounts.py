"""Routes for accounts: who am I, and the admin's list, creation, disabling and tokens of accounts."""

from __future__ import annotations

import datetime as dt
import logging
from typing import Literal

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from app.api.deps import RecordErrorRoute, SessionDep, WhoDep
from app.auth import accounts
from app.auth.deps import ActorDep, Authorized
from app.auth.throttle import SignInThrottle
from app.db.models import Account, audit

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api", tags=["accounts"], route_class=RecordErrorRoute, dependencies=[Authorized])


class MeOut(BaseModel):
    name: str
    role: str
    via: str


class AccountOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    name: str
    role: str
    disabled: bool
    has_password: bool
    created_at: dt.datetime
    last_sign_in_at: dt.datetime | None
    failed_sign_ins: int = Field(0, description="wrong passwords in a row since the last sign-in (this station "
                                 "process's count); past 5 the account is locked for a while (docs/ACCOUNTS.md)")


class AccountIn(BaseModel):
    name: str = Field(min_length=1, max_length=60)
    role: Literal["experimenter", "observer", "admin"]
    password: str | None = Field(None, max_length=200, description="at least 8 characters; none: tokens only")


class AccountPatch(BaseModel):
    disabled: bool | None = None
    password: str | None = Field(None, max_length=200)


def _out(row: Account, throttle: SignInThrottle | None = None) -> AccountOut:
    return AccountOut(name=row.name, role=row.role, disabled=row.disabled, has_password=bool(row.password_hash),
                      created_at=row.created_at, last_sign_in_at=row.last_sign_in_at,
                      failed_sign_ins=throttle.failures(row.name) if throttle is not None else 0)


@router.get("/me", response_model=MeOut, summary="The signed-in account")
def me(actor: ActorDep) -> MeOut:
    assert actor is not None  # authorize answered 401 otherwise
    return MeOut(name=actor.name, role=actor.role, via=actor.via)


@router.get("/accounts", response_model=list[AccountOut], summary="Every account")
def list_accounts(request: Request, db: SessionDep) -> list[AccountOut]:
    throttle = getattr(request.app.state, "sign_in_throttle", None)
    return [_out(a, throttle) for a in db.scalars(select(Account).order_by(Account.name))]


@router.post("/accounts/{name}/unlock", response_model=AccountOut, summary="Clear an account's wrong passwords")
def unlock_account(name: str, request: Request, db: SessionDep, who: WhoDep) -> AccountOut:
    """An account locked by wrong passwords may sign in again at once (audited when it was counted)."""
    try:
        row = accounts.find_account(db, name)
    except accounts.AccountError as exc:
        raise HTTPException(404, str(exc)) from None
    throttle: SignInThrottle | None = getattr(request.app.state, "sign_in_throttle", None)
    failures = throttle.failures(row.name) if throttle is not None else 0
    if throttle is not None and throttle.clear(row.name):
        audit(db, who=who, action="update", table_name="accounts", row_id=row.id, field="failed_sign_ins",
              old_value=failures, new_value=0, reason="unlocked by an admin")
        db.commit()
    return _out(row, throttle)


@router.post("/accounts", status_code=201, response_model=AccountOut, summary="Create an account")
def create_account(body: AccountIn, db: SessionDep, who: WhoDep) -> AccountOut:
    try:
        row = accounts.create_account(db, name=body.name, role=body.role, password=body.password)
    except accounts.AccountError as exc:
        raise HTTPException(409 if "exists" in str(exc) else 422, str(exc)) from None
    audit(db, who=who, action="create", table_name="accounts", row_id=row.id, new_value=f"{row.name} ({row.role})")
    db.commit()
    return _out(row)


@router.patch("/accounts/{name}", response_model=AccountOut, summary="Disable, enable or set a password")
def patch_account(name: str, body: AccountPatch, db: SessionDep, who: WhoDep) -> AccountOut:
    try:
        row = accounts.find_account(db, name)
        if body.password is not None:
            accounts.set_password(db, row, body.password)
            audit(db, who=who, action="update", table_name="accounts", row_id=row.id, field="password")
    except accounts.AccountError as exc:
        raise HTTPException(404 if "no account" in str(exc) else 422, str(exc)) from None
    if body.disabled is not None and body.disabled != row.disabled:
        if body.disabled and row.name == who:
            raise HTTPException(409, "you cannot disable the account you are signed in with")
        audit(db, who=who, action="update", table_name="accounts", row_id=row.id, field="disabled",
              old_value=row.disabled, new_value=body.disabled)
        accounts.set_disabled(db, row, body.disabled)
    db.commit()
    return _out(row)


class TokenOut(BaseModel):
    name: str
    token: str = Field(description="shown once: send it as 'Authorization: Bearer <token>'")


@router.post("/accounts/{name}/tokens", status_code=201, response_model=TokenOut, summary="A new API token")
def create_token(name: str, db: SessionDep, who: WhoDep) -> TokenOut:
    try:
        row = accounts.find_account(db, name)
    except accounts.AccountError as exc:
        raise HTTPException(404, str(exc)) from None
    token = accounts.new_token(db, row)
    audit(db, who=who, action="create", table_name="api_tokens", row_id=row.id, new_value=row.name)
    db.commit()
    return TokenOut(name=row.name, token=token)


class TokenInfo(BaseModel):
    id: int
    created_at: dt.datetime
    last_used_at: dt.datetime | None = Field(description="to the minute; null: never used")
    revoked: bool


@router.get("/accounts/{name}/tokens", response_model=list[TokenInfo], summary="An account's API tokens")
def list_tokens(name: str, db: SessionDep) -> list[TokenInfo]:
    """Every token of the account (never the token itself: only its hash is kept), oldest first."""
    try:
        row = accounts.find_account(db, name)
    except accounts.AccountError as exc:
        raise HTTPException(404, str(exc)) from None
    return [TokenInfo(id=t.id, created_at=t.created_at, last_used_at=t.last_used_at, revoked=t.revoked)
            for t in accounts.tokens_of(db, row)]


@router.post("/accounts/{name}/tokens/{token_id}/revoke", response_model=TokenInfo, summary="Revoke an API token")
def revoke_token(name: str, token_id: int, db: SessionDep, who: WhoDep) -> TokenInfo:
    """The token signs nothing in from now on, for good (audited); revoking it again changes nothing."""
    try:
        row = accounts.find_account(db, name)
        revoked = accounts.revoke_tokens(db, row, token_id)
    except accounts.AccountError as exc:
        raise HTTPException(404, str(exc)) from None
    if revoked:
        audit(db, who=who, action="update", table_name="api_tokens", row_id=token_id, field="revoked",
              old_value=False, new_value=True)
    db.commit()
    tok = next(t for t in accounts.tokens_of(db, row) if t.id == token_id)
    return TokenInfo(id=tok.id, created_at=tok.created_at, last_used_at=tok.last_used_at, revoked=tok.revoked)
