"""The station's pages: sign-in, the experimenter console, the observer's button, the subject screen, admin.

Why server-rendered with a little JavaScript (STYLE.md, "Pages and sign-in"): the pages must run offline on
the station machine with no build step, so Jinja2 templates from ``web/templates`` give the skeleton,
htmx swaps server-rendered fragments (the trial list, the audit table), and small plain scripts in
``web/static`` talk to the same REST API and websockets as any lab script. Every asset, vendored
libraries included, is served from ``/static``; nothing is fetched from elsewhere.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Annotated, cast

from fastapi import APIRouter, Form, Query, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import SessionDep
from app.auth import accounts
from app.auth.accounts import SCREEN_COOKIE, SESSION_COOKIE, Actor
from app.auth.deps import ActorDep, Authorized
from app.auth.rights import LANDING, SCREEN_ROLE, Role, may, page_action
from app.auth.throttle import SignInThrottle
from app.db import records
from app.db.models import Account, Study, Subject, Trial, audit, utcnow
from app.mapping.report import FIGURE_NAMES, REPORT_NUMBERS

log = logging.getLogger(__name__)

WEB = Path(__file__).resolve().parents[1] / "web"
templates = Jinja2Templates(directory=WEB / "templates")
router = APIRouter(include_in_schema=False, dependencies=[Authorized])


def static_files() -> StaticFiles:
    return StaticFiles(directory=WEB / "static")


def landing(actor: Actor) -> str:
    """Where a role lands: its page (a screen pass: its own subject's screen)."""
    if actor.role == SCREEN_ROLE:
        return f"/subject?subject={actor.subject_id}"
    return LANDING[actor.role]


def _safe_next(target: str | None, actor: Actor) -> str:
    """Back to the page that asked for the sign-in, when it is a page of this station the role may open."""
    if target and target.startswith("/") and not target.startswith("//"):
        path = target.split("?", 1)[0]
        action = page_action(path)  # a concrete path: /experimenter/subjects/3 is its template's page
        if action is not None and may(actor.role, action) and not path.startswith("/api/"):
            return target
    return landing(actor)


def _page(request: Request, name: str, actor: Actor | None, status_code: int = 200, **context: object
          ) -> HTMLResponse:
    return templates.TemplateResponse(request, name, {"actor": actor, **context}, status_code=status_code)


def _signed_in(response: Response, request: Request, db: Session, account: Account) -> Response:
    """A new page sign-in of ``account`` (a record that sign-out ends), and its cookie."""
    sessions: accounts.Sessions = request.app.state.sessions
    key = accounts.open_session(db, account, hours=sessions.max_age_s / 3600)
    db.commit()
    response.set_cookie(SESSION_COOKIE, sessions.dumps(key), max_age=int(sessions.max_age_s),
                        httponly=True, samesite="strict", secure=request.url.scheme == "https", path="/")
    return response


@router.get("/login")
def login_page(request: Request, actor: ActorDep, next: str | None = None) -> Response:
    if actor is not None and actor.via == "session":
        return RedirectResponse(_safe_next(next, actor), status_code=303)
    return _page(request, "login.html", None, next=next or "")


@router.post("/login")
def login(request: Request, db: SessionDep, username: Annotated[str, Form(max_length=60)],
          password: Annotated[str, Form(max_length=200)], next: Annotated[str, Form(max_length=500)] = ""
          ) -> Response:
    throttle: SignInThrottle = request.app.state.sign_in_throttle
    client = request.client.host if request.client else "unknown"
    wait = throttle.wait_s(username, client)
    if wait > 0:  # refused at once, nothing hashed: a guesser's flood costs the station nothing
        log.info("sign-in of %r from %s refused: locked for %.0f s more", username, client, wait)
        response = _page(request, "login.html", None, status_code=429, next=next, username=username,
                         error=f"Too many wrong passwords: try again in {math.ceil(wait)} s (an admin can "
                               "unlock the account on the admin page).")
        response.headers["Retry-After"] = str(math.ceil(wait))
        return response
    account = accounts.verify_password(db, username, password)
    if account is None:
        lock = throttle.failed(username, client)
        log.info("sign-in refused for %r from %s%s", username, client, f" (locked for {lock:.0f} s)" if lock else "")
        audit(db, who="anonymous", action="create", table_name="sign_ins", row_id=None, field="refused",
              new_value=username.strip().lower()[:60], reason=f"wrong password or disabled account, from {client}")
        db.commit()
        return _page(request, "login.html", None, status_code=401, next=next, username=username,
                     error="Wrong name or password, or the account is disabled.")
    throttle.succeeded(account.name)
    db.commit()
    actor = Actor(account.id, account.name, cast(Role, account.role), "session")  # role: CHECKed in the table
    log.info("%s (%s) signed in", account.name, account.role)
    return _signed_in(RedirectResponse(_safe_next(next, actor), status_code=303), request, db, account)


@router.post("/logout")
def logout(request: Request, db: SessionDep) -> Response:
    """Ends this sign-in here, on the station (a copy of the cookie signs no one in afterwards)."""
    sessions: accounts.Sessions = request.app.state.sessions
    key = sessions.loads(request.cookies.get(SESSION_COOKIE, ""))
    if key is not None:
        accounts.end_session(db, key, why="signed out")
        db.commit()
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/")
    return response


@router.get("/auth/first")
def first_page(request: Request, db: SessionDep, token: str = "") -> Response:
    if accounts.first_link_valid(db, token) is None:
        return _page(request, "first.html", None, status_code=410, token="",
                     error="This sign-in link is used, expired or unknown. Restart the station with no "
                           "accounts for a new one, or add one with `python -m app users add NAME --role admin`.")
    return _page(request, "first.html", None, token=token)


@router.post("/auth/first")
def first_admin(request: Request, db: SessionDep, token: Annotated[str, Form(max_length=100)],
                username: Annotated[str, Form(max_length=60)], password: Annotated[str, Form(max_length=200)]
                ) -> Response:
    link = accounts.first_link_valid(db, token)
    if link is None:
        return _page(request, "first.html", None, status_code=410, token="",
                     error="This sign-in link is used, expired or unknown.")
    try:
        account = accounts.create_account(db, name=username, role="admin", password=password)
    except accounts.AccountError as exc:
        return _page(request, "first.html", None, status_code=422, token=token, username=username,
                     error=str(exc))
    link.used_at = utcnow()
    audit(db, who=account.name, action="create", table_name="accounts", row_id=account.id,
          new_value=f"{account.name} (admin), from the first start's sign-in link")
    db.commit()
    log.info("first admin %s created from the one-time link", account.name)
    return _signed_in(RedirectResponse("/admin", status_code=303), request, db, account)


@router.get("/")
def index(actor: ActorDep) -> Response:
    assert actor is not None
    return RedirectResponse(landing(actor), status_code=303)


@router.get("/experimenter")
def experimenter(request: Request, actor: ActorDep, db: SessionDep, study: int | None = None) -> Response:
    studies = db.scalars(select(Study).order_by(Study.id)).all()
    definition = request.app.state.study_definition
    chosen = next((s for s in studies if s.id == study), studies[-1] if studies else None)
    subjects = (db.scalars(select(Subject).where(Subject.study_id == chosen.id).order_by(Subject.code)).all()
                if chosen else [])
    return _page(request, "experimenter.html", actor, studies=studies, study=chosen, subjects=subjects,
                 definition_name=definition.name)


@router.get("/experimenter/subjects/{subject_id}")
def console(request: Request, subject_id: int, actor: ActorDep, db: SessionDep) -> Response:
    subject = db.get(Subject, subject_id)
    if subject is None:
        return _page(request, "message.html", actor, status_code=404,
                     message=f"There is no subject {subject_id}.", back="/experimenter")
    settings = request.app.state.settings
    definition = request.app.state.study_definition
    report = {method: numbers for (method, kind), numbers in REPORT_NUMBERS.items() if kind == "single"}
    return _page(request, "console.html", actor, subject=subject, study=subject.study,
                 viser_port=settings.viser_port, questionnaire=definition.questionnaire.model_dump(),
                 report=report, figures=FIGURE_NAMES)


@router.get("/subject")
def subject_screen(request: Request, actor: ActorDep, subject: int | None = None) -> Response:
    settings = request.app.state.settings
    definition = request.app.state.study_definition
    if subject is None and actor is not None and actor.role == SCREEN_ROLE:
        subject = actor.subject_id
    return _page(request, "subject.html", actor, subject_id=subject, viser_port=settings.viser_port,
                 questionnaire=definition.questionnaire.model_dump())


@router.get("/screen/{code}")
def screen_link(request: Request, code: str, db: SessionDep) -> Response:
    """A screen pass's one-time link, opened on the subject's monitor: its cookie signs this browser in
    for that subject's screen only (docs/ACCOUNTS.md). Opened once; the console makes a new one."""
    opened = accounts.open_screen_link(db, code[:100], where=request.client.host if request.client else "unknown")
    if opened is None:
        return _page(request, "message.html", None, status_code=404, back="/login",
                     message="This subject-screen link was opened already, was ended or has expired: make a new "
                             "one on the experimenter's console.")
    row, key = opened
    sessions: accounts.Sessions = request.app.state.sessions
    response = RedirectResponse(f"/subject?subject={row.subject_id}", status_code=303)
    response.set_cookie(SCREEN_COOKIE, sessions.dumps(key), max_age=int((row.expires_at - utcnow()).total_seconds()),
                        httponly=True, samesite="strict", secure=request.url.scheme == "https", path="/")
    return response


@router.get("/observer")
def observer(request: Request, actor: ActorDep) -> Response:
    return _page(request, "observer.html", actor)


@router.get("/admin")
def admin(request: Request, actor: ActorDep) -> Response:
    return _page(request, "admin.html", actor)


@router.get("/fragments/trials/{subject_id}")
def trials_fragment(request: Request, subject_id: int, actor: ActorDep, db: SessionDep) -> Response:
    trials = db.scalars(select(Trial).where(Trial.subject_id == subject_id).order_by(Trial.id)).all()
    return _page(request, "_trials.html", actor, trials=trials)


@router.get("/fragments/trials")
def all_trials_fragment(request: Request, actor: ActorDep, db: SessionDep,
                        limit: Annotated[int, Query(ge=1, le=5000)] = 200) -> Response:
    """The admin's list: the newest trials of every subject, each with its replay."""
    trials = db.scalars(select(Trial).order_by(Trial.id.desc()).limit(limit)).all()
    codes = {sid: code for sid, code in db.execute(select(Subject.id, Subject.code))}
    return _page(request, "_trials.html", actor, trials=trials, subject_codes=codes)


@router.get("/replay/{trial_id}")
def replay_page(request: Request, trial_id: int, actor: ActorDep, db: SessionDep) -> Response:
    trial = db.get(Trial, trial_id)
    if trial is None:
        return _page(request, "message.html", actor, status_code=404, message=f"There is no trial {trial_id}.",
                     back=landing(actor) if actor else "/login")
    return _page(request, "replay.html", actor, trial=trial, subject=db.get(Subject, trial.subject_id))


@router.get("/fragments/audit")
def audit_fragment(request: Request, actor: ActorDep, db: SessionDep, table: str | None = None,
                   who: str | None = None, limit: Annotated[int, Query(ge=1, le=5000)] = 200) -> Response:
    rows = records.audit_entries(db, table_name=table or None, row_id=None, limit=10_000, offset=0)
    if who:
        rows = [r for r in rows if r.who == who]
    rows = list(rows)[-limit:][::-1]  # newest first on the page
    return _page(request, "_audit.html", actor, rows=rows)


async def html_errors(request: Request, exc: StarletteHTTPException) -> Response:
    """A browser opening a page it may not see gets the message as a page; scripts keep the JSON."""
    if request.method == "GET" and "text/html" in request.headers.get("accept", "") and exc.status_code in (
            403, 404) and not request.url.path.startswith("/api/"):
        from app.auth.deps import identify

        actor = identify(request)
        back = landing(actor) if actor else "/login"
        return _page(request, "message.html", actor, status_code=exc.status_code, message=str(exc.detail),
                     back=back)
    return await http_exception_handler(request, exc)
