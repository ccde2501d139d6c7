"""The one table of rights: which action every route is, and which roles may do each action.

Why one table: "may this account do this" is asked by every route (``app.auth.deps.authorize``) and
answered only here, and the tests enumerate this table (every route, every role, allowed and refused) and
fail when a route exists that it does not name. A route missing from it is refused to everyone (403), so
a new route is closed until someone decides who may call it.

The rights, as the study needs them (issue #11): every signed-in role may press the e-stop; the observer
posts eye checks and notes and reads which trial is running, nothing else; the experimenter does
everything on subjects, captures, trials and the arm; the admin reads everything, exports, reads the
audit log and manages accounts; the experimenter and the admin read and regenerate the study report.

The subject's monitor is not an account: the console gives it a screen pass for one subject (issue 23),
whose ``subject`` role sees that subject's screen (its next step, the running capture or trial, the loop's
state and the 3D view), answers that subject's questionnaire and presses the e-stop, nothing else. A
route with a ``{subject_id}`` (or the subject screen's ``?subject=``) is refused to a pass of another
subject (:func:`in_scope`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Literal

Role = Literal["experimenter", "observer", "admin"]
ROLES: tuple[Role, ...] = ("experimenter", "observer", "admin")
#: Who signs in with a screen pass (never an account's role).
SCREEN_ROLE: Literal["subject"] = "subject"
ActorRole = Role | Literal["subject"]
ACTOR_ROLES: tuple[ActorRole, ...] = (*ROLES, SCREEN_ROLE)

Action = Literal["public", "estop", "observe", "view", "person_event", "read", "screen", "screen_page",
                 "questionnaire", "run", "export", "accounts", "report"]

#: action -> the roles that may do it (``public``: no sign-in needed).
ACTIONS: dict[Action, frozenset[ActorRole]] = {
    "public": frozenset(ACTOR_ROLES),
    "estop": frozenset(ACTOR_ROLES),
    "observe": frozenset(ROLES),
    "view": frozenset(ACTOR_ROLES),
    "screen": frozenset({"experimenter", "admin", SCREEN_ROLE}),
    "screen_page": frozenset({"experimenter", SCREEN_ROLE}),
    "questionnaire": frozenset({"experimenter", SCREEN_ROLE}),
    "person_event": frozenset({"experimenter", "observer"}),
    "read": frozenset({"experimenter", "admin"}),
    "run": frozenset({"experimenter"}),
    "export": frozenset({"admin"}),
    "accounts": frozenset({"admin"}),
    "report": frozenset({"experimenter", "admin"}),
}

#: What each action means, for the 403 message ("the observer role may not <this>").
ACTION_WORDS: dict[Action, str] = {
    "public": "open this page",
    "estop": "press the e-stop",
    "observe": "see which trial is running",
    "view": "watch the 3D view",
    "screen": "read what a subject screen shows",
    "screen_page": "open a subject screen",
    "questionnaire": "answer a subject's questionnaire",
    "person_event": "record eye checks and notes",
    "read": "read the station's records and state",
    "run": "run subjects, captures, trials or the arm",
    "export": "export the records or read the audit log",
    "accounts": "manage accounts",
    "report": "read or regenerate the study report",
}

#: (method, route path) -> action. ``WS`` is a websocket. HEAD is answered as GET.
ROUTES: dict[tuple[str, str], Action] = {
    # sign-in, pages and their assets
    ("GET", "/login"): "public",
    ("POST", "/login"): "public",
    ("GET", "/auth/first"): "public",
    ("POST", "/auth/first"): "public",
    ("GET", "/static"): "public",
    ("GET", "/static/swagger-ui"): "public",  # the API documentation's vendored assets
    ("POST", "/logout"): "observe",
    ("GET", "/"): "observe",
    ("GET", "/experimenter"): "run",
    ("GET", "/experimenter/subjects/{subject_id}"): "run",
    ("GET", "/subject"): "screen_page",
    ("GET", "/screen/{code}"): "public",  # a screen pass's one-time link, opened on the subject's monitor
    ("GET", "/observer"): "person_event",
    ("GET", "/admin"): "accounts",
    ("GET", "/fragments/trials/{subject_id}"): "read",
    ("GET", "/fragments/audit"): "export",
    # the 3D view (viser on loopback), relayed: any signed-in role may watch
    ("GET", "/view"): "view",
    ("GET", "/view/{path:path}"): "view",
    ("WS", "/view"): "view",
    ("GET", "/fragments/trials"): "read",
    ("GET", "/replay/{trial_id}"): "read",
    # the replay's own viser view, relayed like the live one (loopback only)
    ("GET", "/replay-view"): "read",
    ("GET", "/replay-view/{path:path}"): "read",
    ("WS", "/replay-view"): "read",
    # the API's own documentation
    ("GET", "/openapi.json"): "read",
    ("GET", "/docs"): "read",
    ("GET", "/docs/oauth2-redirect"): "read",
    ("GET", "/redoc"): "read",
    # accounts
    ("GET", "/api/me"): "observe",
    ("GET", "/api/accounts"): "accounts",
    ("POST", "/api/accounts"): "accounts",
    ("PATCH", "/api/accounts/{name}"): "accounts",
    ("POST", "/api/accounts/{name}/tokens"): "accounts",
    ("GET", "/api/accounts/{name}/tokens"): "accounts",
    ("POST", "/api/accounts/{name}/unlock"): "accounts",
    ("POST", "/api/accounts/{name}/tokens/{token_id}/revoke"): "accounts",
    # the observer's view of the running trial
    ("GET", "/api/observer/trial"): "observe",
    # station and devices
    ("GET", "/api/health"): "read",
    ("GET", "/api/pedal/latest"): "read",
    ("POST", "/api/pedal/tare"): "run",
    ("PUT", "/api/virtual/foot"): "run",
    ("PUT", "/api/virtual/buttons"): "run",
    ("PUT", "/api/virtual/board"): "run",
    ("POST", "/api/virtual/{kind}/{action}"): "run",
    ("WS", "/ws/live"): "read",
    # the control loop
    ("GET", "/api/teleop/state"): "read",
    ("GET", "/api/teleop/plan"): "read",
    ("POST", "/api/teleop/run"): "run",
    ("POST", "/api/teleop/stop"): "run",
    ("POST", "/api/teleop/estop"): "estop",
    ("POST", "/api/teleop/estop/reset"): "run",
    ("POST", "/api/teleop/reset-arm"): "run",
    ("PUT", "/api/teleop/interface"): "run",
    ("PUT", "/api/teleop/button-level"): "run",
    ("GET", "/api/teleop/results"): "read",
    ("GET", "/api/teleop/events"): "read",
    ("WS", "/ws/state"): "screen",
    # the trial replay (docs/REPLAY_AND_LSL.md)
    ("POST", "/api/replay"): "read",
    ("GET", "/api/replay"): "read",
    ("POST", "/api/replay/play"): "read",
    ("POST", "/api/replay/pause"): "read",
    ("PUT", "/api/replay/speed"): "read",
    ("POST", "/api/replay/seek"): "read",
    # the study's records
    ("POST", "/api/studies"): "run",
    ("GET", "/api/studies"): "read",
    ("GET", "/api/studies/{study_id}"): "read",
    ("POST", "/api/studies/{study_id}/subjects"): "run",
    ("GET", "/api/studies/{study_id}/subjects"): "read",
    ("GET", "/api/subjects/{subject_id}"): "read",
    ("PATCH", "/api/subjects/{subject_id}"): "run",
    ("GET", "/api/subjects/{subject_id}/schedule"): "read",
    ("GET", "/api/subjects/{subject_id}/next-action"): "screen",
    ("GET", "/api/subjects/{subject_id}/running"): "screen",
    ("POST", "/api/subjects/{subject_id}/screen-pass"): "run",
    ("POST", "/api/subjects/{subject_id}/screen-pass/end"): "run",
    ("POST", "/api/subjects/{subject_id}/sessions"): "run",
    ("POST", "/api/sessions/{session_id}/end"): "run",
    ("GET", "/api/subjects/{subject_id}/sessions"): "read",
    ("POST", "/api/subjects/{subject_id}/dominant-leg/kicks"): "run",
    ("PUT", "/api/subjects/{subject_id}/dominant-leg"): "run",
    ("GET", "/api/subjects/{subject_id}/dominant-leg"): "read",
    ("POST", "/api/subjects/{subject_id}/captures"): "run",
    ("POST", "/api/captures/{capture_id}/finish"): "run",
    ("GET", "/api/subjects/{subject_id}/captures"): "read",
    ("POST", "/api/subjects/{subject_id}/diagonals/skip"): "run",
    ("POST", "/api/subjects/{subject_id}/mapping-models"): "run",
    ("GET", "/api/subjects/{subject_id}/mapping-models"): "read",
    ("GET", "/api/mapping-models/{model_id}"): "read",
    ("POST", "/api/mapping-models/{model_id}/activate"): "run",
    ("POST", "/api/subjects/{subject_id}/mapping/fit"): "run",
    ("POST", "/api/subjects/{subject_id}/trials"): "run",
    ("GET", "/api/subjects/{subject_id}/trials"): "read",
    ("GET", "/api/trials/{trial_id}"): "read",
    ("POST", "/api/trials/{trial_id}/run"): "run",
    ("POST", "/api/trials/{trial_id}/finish"): "run",
    ("POST", "/api/trials/{trial_id}/interrupt"): "run",
    ("PATCH", "/api/trials/{trial_id}"): "run",
    ("POST", "/api/subjects/{subject_id}/breaks"): "run",
    ("POST", "/api/breaks/{break_id}/end"): "run",
    ("POST", "/api/events"): "person_event",  # a wrong movement is the experimenter's: BODY_ACTIONS
    ("GET", "/api/events"): "read",
    ("POST", "/api/subjects/{subject_id}/questionnaires"): "questionnaire",
    ("GET", "/api/subjects/{subject_id}/questionnaires"): "read",
    ("GET", "/api/audit"): "export",
    ("GET", "/api/export"): "export",
    ("GET", "/api/export/all.zip"): "export",
    ("GET", "/api/export/codebook.csv"): "export",
    ("GET", "/api/export/{name}.csv"): "export",
    ("GET", "/api/export/trials/{trial_id}/samples.parquet"): "export",
    ("GET", "/api/export/captures/{capture_id}/samples.parquet"): "export",
    # the study report (app/analysis): the experimenter and the admin read and regenerate it
    ("GET", "/api/analysis/report"): "report",
    ("POST", "/api/analysis/report"): "report",
    ("GET", "/api/analysis/report.html"): "report",
    ("GET", "/api/analysis/numbers.csv"): "report",
}

#: Routes whose action depends on one field of the JSON body: (method, path) -> (field, value -> action).
#: The observer records eye checks and notes; a wrong movement is the experimenter's call (A3).
BODY_ACTIONS: dict[tuple[str, str], tuple[str, dict[str, Action]]] = {
    ("POST", "/api/events"): ("type", {"wrong_movement": "run"}),
}

#: Where each role lands after signing in (a screen pass: its subject's screen).
LANDING: dict[ActorRole, str] = {"experimenter": "/experimenter", "observer": "/observer", "admin": "/admin",
                                 SCREEN_ROLE: "/subject"}


def action_of(method: str, path: str) -> Action | None:
    """The action of a route, or None when the table does not name it (then it is refused)."""
    return ROUTES.get(("GET" if method == "HEAD" else method, path))


def page_action(path: str) -> Action | None:
    """The action of the GET route a concrete path belongs to (``/experimenter/subjects/3`` is
    ``/experimenter/subjects/{subject_id}``'s), or None when no route of the table matches it."""
    exact = ROUTES.get(("GET", path))
    if exact is not None:
        return exact
    for pattern, action in _GET_PATTERNS:
        if pattern.fullmatch(path):
            return action
    return None


_GET_PATTERNS: tuple[tuple[re.Pattern[str], Action], ...] = tuple(
    (re.compile(re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template))), action)
    for (method, template), action in ROUTES.items() if method == "GET" and "{" in template
)


def may(role: str | None, action: Action) -> bool:
    """May an account of ``role`` (None: nobody signed in) do ``action``?"""
    if action == "public":
        return True
    return role is not None and role in ACTIONS[action]


def in_scope(role: str | None, own_subject: int | None, path_params: Mapping[str, object],
             query: Mapping[str, str]) -> bool:
    """A screen pass reaches its own subject only: a route's ``{subject_id}``, and the subject screen's
    ``?subject=``, must be its subject's. Other roles are not scoped."""
    if role != SCREEN_ROLE:
        return True
    return all(value is None or str(value) == str(own_subject)
               for value in (path_params.get("subject_id"), query.get("subject")))
