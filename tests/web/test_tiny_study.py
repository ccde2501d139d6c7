"""One subject of experiments/tiny.json from sign-in to `done` in the experimenter's console, in Chromium.

The experimenter's browser performs every step the protocol card shows; the virtual pedal is scripted during
the captures (the push the card asks for); an observer in a second browser context posts an eye check in
every trial, and the subject screen, opened from the console, shows the countdowns the subject follows.
The admin's export then holds every trial and eye check.

The study is tiny.json with fewer successes per block (see ``browser_study``): every step kind of the
protocol is still walked - days and their parts with the rest between them, the dominant leg, every
capture, a button round, the fit, practice, trials of both tasks on both interfaces, a break with a layout
change, the questionnaire. This is a test of the pages, not of the operator (tests/tasks and tests/app run
whole blocks on the loop): every trial is started from the console and runs on the loop, but the virtual
operator of app/demo.py drives only two of them to the end, one peg trial and one wire trial, one on each
interface, through the station's own input path (virtual device -> pty -> link -> mapping -> rate law ->
arm), so that the task's scoring ends a trial and the console follows it on both tasks and both input
paths. The other trials are marked completed by mouse on the console ("Mark completed…", with a reason), as
a conductor ends a trial the scoring cannot end.

One walk, in steps: the tests of this module share one station, one database and one subject
(module-scoped fixtures). pytest runs a file's tests in the order they are written, and each test walks
the protocol on from where the one before it left the subject: it checks that precondition first and
fails saying which earlier test did not get there, then asserts its own pages' behaviour. The last test
checks the whole walk (every step kind, every eye check, the export).
"""

from __future__ import annotations

import csv
import io
import json
import re
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import get_args

import httpx
import numpy as np
import pytest

from app.api.runs import active_mapping
from app.control.ratelaw import ForceRateConfig
from app.demo import ButtonHand, OperatorConfig, PedalHand, PegOperator, WireOperator
from app.settings import Settings
from app.study.engine import ActionKind
from hardware.virtual.script import DIRECTION_WRENCH
from tests.app.conftest import wait_for
from tests.web.conftest import HANG_GUARD_MS, serve, shot, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
STEP_TIMEOUT_S = 300.0  # one trial on a loaded 2-core machine


# the trials the virtual operator drives to the task's end (the first of each pair): one per task, one
# on each interface; the pedal is the faster of the two to a peg board, the wire's path is axis-aligned
DRIVEN = (("peg", "pedal"), ("wire", "buttons"))
BY_HAND_REASON = "scored by eye: the board's LED stuck"  # what the conductor types for a trial marked by hand
PART_REST_S = 2.0  # the rest between the two parts of day 3: the console counts it down
PEG_LIMIT_S = 3600.0


def browser_study(folder: Path) -> Path:
    """experiments/tiny.json with the fewest trials that still walk every step kind: one peg success per
    interface on day 2, two wire successes on day 3 with a break and the path change between them and a
    rest between its parts; day 4 is the questionnaire (its test blocks are trials like the others). The captures
    keep A3.3's own timing (rest 5 s, get ready 1 s, hold 1 s) and the first practice and the breaks last a
    few seconds, so the subject screen's countdowns can be seen. Written with absolute board paths."""
    tiny = REPO / "experiments" / "tiny.json"
    study = json.loads(tiny.read_text(encoding="utf-8"))
    study["name"] = "tiny-browser"
    for task in study["tasks"].values():
        task["board"] = str((tiny.parent / task["board"]).resolve())
    # A3's 60 s peg limit makes a trial failed, and the block asks for another, forever on a host so loaded
    # that the arm keeps stopping on stale input; here every trial must succeed, on any host (the limit
    # itself is scored in tests/tasks)
    study["tasks"]["peg"]["time_limit_s"] = PEG_LIMIT_S
    for day in study["days"]:
        if day["day"] == 4:
            day["phases"] = [p for p in day["phases"] if p["kind"] == "questionnaire"]
            day.pop("parts", None)
        for phase in day["phases"]:
            if phase["kind"] == "calibration":
                phase["rest"]["duration_s"] = 5.0
                phase["single"]["hold_s"] = phase["diagonal"]["hold_s"] = 1.0
            if phase["kind"] != "task_block":
                continue
            phase["practice_s"] = 3 if day["day"] == 2 else 1
            if day["day"] == 3:
                phase.update(successes_required=2, break_after_successes=1, break_s=3,
                             layout_change_after_successes=1)
            else:
                phase.update(successes_required=1, break_after_successes=None,
                             layout_change_after_successes=None)
        if day["day"] == 3:
            day["parts"]["min_rest_s"] = PART_REST_S
    path = folder / "tiny-browser.json"
    path.write_text(json.dumps(study, indent=2), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[object]:
    folder = tmp_path_factory.mktemp("tiny")
    settings = Settings(data_dir=folder / "data", viser_port=0, study_file=browser_study(folder), _env_file=None)
    yield from serve(settings)


class Operator(threading.Thread):
    """The demo's virtual operator on the station's running trial, until the run ends."""

    def __init__(self, station, run: dict, subject_id: int) -> None:
        super().__init__(name="virtual-operator", daemon=True)
        self.teleop = station.app.state.station.teleop
        self.stop_now = threading.Event()
        self.run_info = run
        self.error: BaseException | None = None
        devices = station.app.state.station.virtual
        if run["interface"] == "pedal":
            with station.app.state.sessionmaker() as db:
                _, _, zero = active_mapping(db, subject_id)
            law = replace(ForceRateConfig(), zero=zero) if zero is not None else ForceRateConfig()
            self.hand = PedalHand(devices["pedal"], law=law)  # inverts the subject's own zero band
        else:
            cfg = self.teleop.config
            self.hand = ButtonHand(devices["buttons"], speed_mm_s=cfg.buttons.levels_mm_s[cfg.button_level])

    def run(self) -> None:
        try:
            self._drive()
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.hand.neutral()

    def _drive(self) -> None:
        cfg = OperatorConfig()
        snap = self.teleop.snapshot()
        run = self.run_info
        if run["task"] == "peg":
            peg = PegOperator(self.teleop.peg_spec.board(int(run.get("arrangement") or 0)),
                              np.asarray(snap["tcp_mm"], float), cfg)
            wire = None
        else:
            peg, wire = None, WireOperator(self.teleop.wire_boards[run["wire_path"]], cfg)
        led_start = None
        period = 1.0 / cfg.rate_hz
        while not self.stop_now.is_set():
            snap = self.teleop.snapshot()
            current = snap.get("run")
            if current is None:
                return
            if snap["safety"]["stopped"]:
                self.hand.neutral()
            else:
                tcp = np.asarray(snap["tcp_mm"], float)
                if peg is not None:
                    leds = list(current["leds"])
                    led_start = led_start or leds
                    v3 = peg.step(tcp, [a != b for a, b in zip(leds, led_start, strict=True)], now_s=time.monotonic())
                else:
                    v3 = wire.step(tcp)
                yaw = float(snap["tool_yaw_rad"])
                wz = -cfg.yaw_gain_per_s * yaw if abs(yaw) > 0.005 else 0.0
                self.hand.drive(np.array([v3[0], v3[1], v3[2], wz]))
            self.stop_now.wait(period)  # the operator's own pace (50 updates/s), not a synchronisation


def _api(station, method: str, path: str, role: str = "experimenter", **kw) -> httpx.Response:
    response = httpx.request(method, station.base + path, headers=station.headers(role), timeout=60, **kw)
    assert response.status_code < 400, (path, response.text)
    return response


def _next(station, sid: int) -> dict:
    return _api(station, "GET", f"/api/subjects/{sid}/next-action").json()["action"]


def _key(a: dict) -> tuple:
    return tuple(a.get(k) for k in ("kind", "day", "step", "direction", "rep", "round", "trial_index", "task",
                                     "interface", "phase", "started_at", "part"))


def _wait_change(station, sid: int, before: dict, timeout: float = HANG_GUARD_MS / 1000) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        a = _next(station, sid)
        if _key(a) != _key(before):
            return a
        assert time.monotonic() < deadline, f"the step did not advance: {before['kind']} {before['instruction']}"
        time.sleep(0.2)  # polling interval of the condition above


def _foot(station, wrench) -> None:
    _api(station, "PUT", "/api/virtual/foot", json=dict(zip(("fx", "fy", "m", "pitch"), map(float, wrench), strict=True)))


def _audited_by(station, trial_id: int) -> str:
    """Who ended the trial: "station" when the task's scoring on the loop did, else the account's name
    (then with the reason the conductor gave for marking it by hand)."""
    audit = _api(station, "GET", "/api/audit", role="admin", params={"table": "trials", "row_id": trial_id}).json()
    ends = [e for e in audit if e["field"] == "status" and e["old_value"] == "running"]
    assert len(ends) == 1, (trial_id, audit)
    if ends[0]["who"] != "station":
        assert ends[0]["reason"] == BY_HAND_REASON, ends[0]
    return ends[0]["who"]


@dataclass
class Walk:
    """The subject's walk through the protocol, shared by this module's tests (in file order)."""

    station: object
    browser: object
    page: object = None          # the experimenter's console
    tablet: object = None        # the observer's tablet
    screen: object = None        # the subject screen, opened from the console
    contexts: list = field(default_factory=list)
    sid: int | None = None
    action: dict | None = None
    kinds: list[str] = field(default_factory=list)
    eye_checks: int = 0
    seen_on_screen: set[str] = field(default_factory=set)
    shots: set[str] = field(default_factory=set)
    driven: dict[tuple[str, str], int] = field(default_factory=dict)  # (task, interface) -> trial id
    page_errors: list[str] = field(default_factory=list)
    screen_errors: list[str] = field(default_factory=list)

    def require(self, what: str, ok: Callable[[dict], bool], by: str) -> None:
        """This test's precondition: the subject stands where the earlier test `by` left them."""
        if self.sid is None or self.screen is None:
            pytest.fail("no subject and no subject screen yet: this test continues the walk that "
                        "test_the_console_creates_the_study_and_the_subject_and_opens_the_subject_screen starts "
                        f"and {by} brings to its start; run the whole file (pytest runs it in order)")
        if not ok(self.action):
            pytest.fail(f"the subject should be at {what} (left there by {by}, which runs before this test); "
                        f"the next action is {self.action['kind']} of day {self.action.get('day')}: "
                        f"{self.action['instruction']!r}")

    def on_screen(self, phase: str, words: str) -> None:
        """The subject screen counts ``phase`` down with ``words`` in its instruction (checked once per phase)."""
        if phase in self.seen_on_screen:
            return
        self.seen_on_screen.add(phase)
        screen = self.screen
        # the subject screen in front while it is read: it draws on animation frames, which Chromium
        # throttles for a window behind another (a 1 s hold could pass undrawn); the console after
        screen.bring_to_front()
        try:
            # the count and the instruction read together, in the page, at a moment the phase is shown
            # (a 1 s hold can end between two reads from here on a loaded host)
            count, instruction = screen.wait_for_function(
                "p => { const n = document.getElementById('s-count'); "
                "return n.dataset.phase === p && n.textContent.trim() !== '' "
                "? [n.textContent.trim(), document.getElementById('s-instruction').textContent] : null; }",
                arg=phase, timeout=60000, polling=50).json_value()
            shot(screen, f"subject-{phase}")
        finally:
            self.page.bring_to_front()
        assert re.fullmatch(r"\d+(\.\d)? s", count), count
        assert words in instruction, instruction

    def until(self, stop: Callable[[dict], bool], steps: int = 200) -> list[str]:
        """Perform the card's steps in the browser until ``stop(next action)``; the kinds walked."""
        walked = []
        for _ in range(steps):
            if stop(self.action):
                return walked
            assert self.action["kind"] != "done", f"the protocol ended before this test's steps: {walked}"
            walked.append(self.action["kind"])
            self.kinds.append(self.action["kind"])
            self.step(self.action)
            try:
                self.action = _wait_change(self.station, self.sid, self.action, timeout=STEP_TIMEOUT_S)
            except AssertionError as exc:  # what the console showed when the step did not take
                shot(self.page, "console-step-did-not-advance")
                raise AssertionError(f"{exc}; the console's errors: {self.page.inner_text('#errors')!r}, "
                                     f"its card: {self.page.inner_text('#pa-instruction')!r}, page errors "
                                     f"{self.page_errors}; steps so far {self.kinds}") from exc
        raise AssertionError(f"{steps} steps without getting there: {walked}")

    def step(self, action: dict) -> None:
        station, page = self.station, self.page
        primary = page.get_by_test_id("primary-action")
        kind = action["kind"]
        if kind != "wait_trial_running":  # (a practice's own countdown keeps its card until it ends)
            try:
                page.wait_for_function("a => document.getElementById('pa-instruction').textContent === a",
                                       arg=action["instruction"], timeout=30000)
            except Exception as exc:
                shot(page, "console-stuck")
                raise AssertionError(f"the card shows {page.inner_text('#pa-instruction')!r}, not {kind}: "
                                     f"{action['instruction']!r}; errors: {page.inner_text('#errors')!r}; "
                                     f"steps so far {self.kinds}") from exc
        if kind not in self.shots:
            self.shots.add(kind)
            shot(page, f"console-{kind}")
        if kind == "dominant_leg":
            page.get_by_test_id({"kick": "kick-right", "self_report": "self-right"}.get(action["step"], "backup-right")).click()
        elif kind == "capture" and action["optional"]:
            page.get_by_test_id("skip-diagonals").click()
        elif kind == "capture":
            primary.click()
            countdown = page.locator("#pa-countdown")
            if action["direction"] == "rest":
                self.on_screen("rest", "Rest your foot")
            else:
                page.wait_for_function("document.getElementById('pa-countdown').dataset.phase === 'ready'")
                _foot(station, DIRECTION_WRENCH[action["direction"]])  # the subject pushes as asked
                self.on_screen("hold", "and hold it")
            page.wait_for_function("document.getElementById('pa-countdown').dataset.phase === 'ended'",
                                   timeout=30000)
            _foot(station, (0, 0, 0, 0))
            assert countdown.is_visible()
            page.get_by_test_id("primary-action").click()  # keep the capture
        elif kind == "button_round":
            primary.click()
            page.get_by_text("Round done").click()
        elif kind == "break":
            primary.click()
            page.wait_for_function("document.getElementById('pa-countdown').dataset.phase === 'break'")
            self.on_screen("break", "Break")
            # the experimenter ends the break once the subject screen says it is over
            self.screen.wait_for_function(
                "() => document.getElementById('s-count').dataset.phase === 'ended' && "
                "document.getElementById('s-instruction').textContent.includes('The break is over')",
                timeout=30000)
            page.get_by_text("End the break").click()
        elif kind == "practice":
            primary.click()  # the practice runs on the loop for its seconds, then ends itself
            self.on_screen("practice", "Practice")
        elif kind == "trial":
            self.trial(action)
        elif kind == "questionnaire":
            for item in ("Q1", "Q2", "Q3", "Q4", "Q5", "Q6"):
                page.locator(f'input[name="{item}"]').first.check()
            primary.click()
        elif kind in ("wait_trial_running", "part_rest"):
            pass  # a practice or trial still running, or the rest between parts: their end moves it on
        else:  # start_day, end_of_day, fit_mapping: one button each
            primary.click()

    def trial(self, action: dict) -> None:
        """Started from the console on the loop, an eye check from the tablet; then the operator drives it
        to the task's end (the first trial of each pair in DRIVEN), or the conductor marks it completed on
        the console, with a reason."""
        station, teleop = self.station, self.station.app.state.station.teleop
        self.page.get_by_test_id("primary-action").click()
        # a hang guard: the run begins after the arm's move to its start, which a starved host makes slow
        deadline = time.monotonic() + HANG_GUARD_MS / 1000
        while teleop.snapshot().get("run") is None:
            assert time.monotonic() < deadline, f"the trial did not start on the loop: {self.page_errors}"
            time.sleep(0.05)  # polling interval of the condition above
        running = [t for t in _api(station, "GET", f"/api/subjects/{self.sid}/trials").json()
                   if t["status"] == "running"]
        assert [(t["task"], t["interface"], t["phase"]) for t in running] == [
            (action["task"], action["interface"], action["phase"])], running
        trial_id = running[0]["id"]
        drive = (action["task"], action["interface"]) in DRIVEN and (action["task"], action["interface"]) not in self.driven
        operator = None
        if drive:
            self.driven[(action["task"], action["interface"])] = trial_id
            operator = Operator(station, action, self.sid)
            operator.start()
        # the observer sees this trial and marks one look at the foot: start, then stop
        tablet = self.tablet
        tablet.wait_for_function(
            "w => { const t = document.querySelector('[data-testid=observer-trial]').textContent; "
            "return t.startsWith(w); }",
            arg=f"Trial {action['trial_index']} · subject B01 · {action['task']} with the {action['interface']} "
                f"({action['phase']})")
        tablet.get_by_test_id("eye-check").tap()
        tablet.wait_for_function("document.querySelector('[data-testid=pending-count]').textContent === '0' && "
                                 "document.querySelector('[data-testid=eye-check-state]').dataset.state === 'looking'")
        tablet.get_by_test_id("eye-check").tap()
        tablet.wait_for_function("document.querySelector('[data-testid=pending-count]').textContent === '0' && "
                                 "document.querySelector('[data-testid=eye-check-state]').dataset.state === 'not-looking'")
        self.eye_checks += 1
        if self.eye_checks == 1:
            shot(tablet, "observer-during-trial")
            self.page.wait_for_function("document.getElementById('tl-clock').textContent !== '–'")  # live on the card
            shot(self.page, "console-trial-running")
        if operator is not None:
            operator.join(STEP_TIMEOUT_S)
            operator.stop_now.set()
            assert operator.error is None, operator.error
            assert not operator.is_alive(), f"the operator did not end trial {trial_id} in {STEP_TIMEOUT_S} s"
        else:  # the conductor marks it completed by mouse, with the reason the console asks for
            mark = self.page.get_by_test_id("finish-completed")
            mark.wait_for(state="visible")
            mark.click()
            wait_for(lambda: _api(station, "GET", f"/api/trials/{trial_id}").json()["status"] == "completed", 30)

    def trials(self, **match: object) -> list[dict]:
        return [t for t in _api(self.station, "GET", f"/api/subjects/{self.sid}/trials").json()
                if all(t[k] == v for k, v in match.items())]


@pytest.fixture(scope="module")
def walk(browser, station) -> Iterator[Walk]:
    w = Walk(station=station, browser=browser)
    yield w
    for context in w.contexts:
        context.close()


def test_the_console_creates_the_study_and_the_subject_and_opens_the_subject_screen(walk: Walk) -> None:
    station, browser = walk.station, walk.browser
    exp = browser.new_context(viewport={"width": 1280, "height": 800})
    obs = browser.new_context(viewport={"width": 1024, "height": 768}, has_touch=True)
    walk.contexts += [exp, obs]
    page = walk.page = exp.new_page()
    page.on("pageerror", lambda exc: walk.page_errors.append(str(exc)))
    # the reasons the console asks: marking a trial by hand (typed), skipping the diagonals (its default)
    page.on("dialog", lambda dialog: dialog.accept(BY_HAND_REASON) if "by hand" in dialog.message else dialog.accept())
    walk.tablet = obs.new_page()
    sign_in(walk.tablet, station, "obi", "/observer")

    sign_in(page, station, "ana", "/experimenter")
    page.get_by_test_id("study-name").fill("tiny in the browser")
    page.get_by_test_id("create-study").click()
    page.wait_for_url("**/experimenter?study=*")
    page.get_by_test_id("subject-code").fill("B01")
    page.get_by_test_id("subject-sex").select_option("female")
    page.get_by_test_id("subject-age").fill("29")
    page.get_by_test_id("create-subject").click()
    page.wait_for_url("**/experimenter/subjects/*")
    sid = int(page.url.rsplit("/", 1)[1])
    subject = _api(station, "GET", f"/api/subjects/{sid}").json()
    assert (subject["code"], subject["sex"], subject["age"]) == ("B01", "female", 29), subject

    # the subject's monitor, opened from the console as the experimenter would
    with page.expect_popup() as popup:
        page.get_by_test_id("open-subject-screen").click()
    screen = popup.value
    screen.wait_for_load_state()
    assert screen.url.endswith(f"/subject?subject={sid}")
    screen.on("pageerror", lambda exc: walk.screen_errors.append(str(exc)))
    # the popup's window starts out covering the console's, and Chromium then paints the console at ~5
    # frames/s: every click waits on those frames. The experimenter works at the console, the subject
    # looks at their own monitor: both windows shown, both pages paint (and are checked) at full rate
    page.bring_to_front()
    walk.sid, walk.screen = sid, screen
    walk.action = _next(station, sid)
    assert (walk.action["kind"], walk.action["day"]) == ("start_day", 1), walk.action
    page.wait_for_function("a => document.getElementById('pa-instruction').textContent === a",
                           arg=walk.action["instruction"])
    screen.wait_for_function("document.getElementById('s-instruction').textContent === "
                             "'Please wait for the experimenter.'")
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)


def test_the_dominant_leg_test_and_the_captures_with_the_subject_screens_countdowns(walk: Walk) -> None:
    walk.require("the start of day 1", lambda a: (a["kind"], a["day"]) == ("start_day", 1),
                 "test_the_console_creates_the_study_and_the_subject_and_opens_the_subject_screen")
    walked = walk.until(lambda a: a["kind"] == "button_round")
    assert {"start_day", "dominant_leg", "capture"} <= set(walked), walked
    assert {"rest", "hold"} <= walk.seen_on_screen, walk.seen_on_screen
    leg = _api(walk.station, "GET", f"/api/subjects/{walk.sid}/dominant-leg").json()
    assert leg["result"] == "right", leg
    captures = _api(walk.station, "GET", f"/api/subjects/{walk.sid}/captures").json()
    kept = sorted(c["direction"] for c in captures if c["interface"] == "pedal" and c["status"] == "completed")
    assert kept == sorted(["rest", "F", "B", "L", "R", "TU", "TD", "S", "P"]), captures  # the diagonals skipped
    assert all(c["n_samples"] > 0 for c in captures if c["status"] == "completed"), captures
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)


def test_the_button_round_the_fit_and_the_first_practice(walk: Walk) -> None:
    walk.require("the button round of day 1", lambda a: a["kind"] == "button_round",
                 "test_the_dominant_leg_test_and_the_captures_with_the_subject_screens_countdowns")
    walked = walk.until(lambda a: a["kind"] == "trial")
    assert {"button_round", "fit_mapping", "end_of_day", "start_day", "practice"} <= set(walked), walked
    # the fit's accuracy table is on the console, and the mapping is the subject's
    assert walk.page.get_by_test_id("accuracy-table").is_visible()
    models = _api(walk.station, "GET", f"/api/subjects/{walk.sid}/mapping-models").json()
    assert [m["method"] for m in models if m["active"]] == ["statics"], models
    assert "practice" in walk.seen_on_screen, walk.seen_on_screen
    practices = walk.trials(phase="practice")
    assert [t["status"] for t in practices] == ["completed"], practices
    assert (walk.action["day"], walk.action["task"]) == (2, "peg"), walk.action
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)


def test_the_peg_trials_on_both_interfaces_with_the_observers_eye_checks(walk: Walk) -> None:
    walk.require("the first peg trial of day 2", lambda a: (a["kind"], a["day"], a["task"]) == ("trial", 2, "peg"),
                 "test_the_button_round_the_fit_and_the_first_practice")
    walked = walk.until(lambda a: a["day"] == 3)
    assert walked.count("trial") == 2, walked
    peg = walk.trials(task="peg", phase="task")
    assert sorted(t["interface"] for t in peg) == ["buttons", "pedal"], peg
    assert [t["status"] for t in peg] == ["completed", "completed"], peg
    assert [t["eye_checks_count"] for t in peg] == [1, 1], peg
    # the pedal's ended by the task's scoring on the loop (the operator drove it), the other by the script
    pedal = next(t for t in peg if t["interface"] == "pedal")
    assert walk.driven.get(("peg", "pedal")) == pedal["id"], (walk.driven, peg)
    assert {t["interface"]: _audited_by(walk.station, t["id"]) for t in peg} == {"pedal": "station", "buttons": "ana"}
    assert pedal["completion_time_s"] and pedal["completion_time_s"] > 0, pedal
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)


def test_the_wire_trials_with_the_break_the_layout_change_and_the_part_rest(walk: Walk) -> None:
    walk.require("the start of day 3", lambda a: (a["kind"], a["day"]) == ("start_day", 3),
                 "test_the_peg_trials_on_both_interfaces_with_the_observers_eye_checks")
    walked = walk.until(lambda a: a["day"] == 4)
    assert walked.count("trial") == 4 and walked.count("break") == 2 and "part_rest" in walked, walked
    assert "break" in walk.seen_on_screen, walk.seen_on_screen
    wire = walk.trials(task="wire", phase="task")
    assert [t["status"] for t in wire] == ["completed"] * 4, wire
    assert [t["eye_checks_count"] for t in wire] == [1] * 4, wire
    # each interface's block changes the path after its first success (and the break)
    for iface in ("pedal", "buttons"):
        assert [t["wire_path"] for t in wire if t["interface"] == iface] == ["w120x90", "w120x70"], wire
    # the first on the buttons ended by the wire's scoring on the loop (the operator drove it), the rest by the script
    driven = next(t for t in wire if t["interface"] == "buttons")
    assert walk.driven.get(("wire", "buttons")) == driven["id"], (walk.driven, wire)
    assert {t["id"]: _audited_by(walk.station, t["id"]) for t in wire} == {
        t["id"]: "station" if t["id"] == driven["id"] else "ana" for t in wire}, wire
    assert driven["completion_time_s"] and driven["completion_time_s"] > 0, driven
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)


def test_the_questionnaire_protocol_complete_and_the_admins_export(walk: Walk) -> None:
    walk.require("day 4", lambda a: a["day"] == 4,
                 "test_the_wire_trials_with_the_break_the_layout_change_and_the_part_rest")
    station, page = walk.station, walk.page
    walked = walk.until(lambda a: a["kind"] == "done")
    assert walked.count("questionnaire") == 2, walked
    answered = _api(station, "GET", f"/api/subjects/{walk.sid}/questionnaires").json()
    assert sorted(q["interface"] for q in answered) == ["buttons", "pedal"], answered
    walk.screen.wait_for_function("document.getElementById('s-instruction').textContent.includes('complete')")
    page.wait_for_function("document.getElementById('pa-head').textContent === 'Protocol complete'")
    shot(page, "console-done")
    assert walk.page_errors == [] and walk.screen_errors == [], (walk.page_errors, walk.screen_errors)
    for context in walk.contexts:  # their pages' polling and painting would slow the export down
        context.close()
    walk.contexts.clear()

    # the whole walk: every step kind of the protocol (a running practice may end between two polls),
    # the subject screen's countdowns, the path change, one eye check in each trial
    assert set(get_args(ActionKind)) - {"done", "wait_trial_running"} <= set(walk.kinds), walk.kinds
    assert walk.seen_on_screen == {"rest", "hold", "practice", "break"}
    trials = walk.trials()
    scored = [t for t in trials if t["phase"] != "practice"]
    assert {t["wire_path"] for t in scored if t["task"] == "wire"} == {"w120x90", "w120x70"}  # the path changed
    assert {(t["task"], t["interface"], t["phase"]) for t in scored} == {
        (task, iface, phase) for iface in ("pedal", "buttons")
        for task, phase in (("peg", "task"), ("wire", "task"))}
    assert all(t["status"] in ("completed", "failed") for t in trials), [t["status"] for t in trials]
    assert sum(t["eye_checks_count"] for t in scored) == walk.eye_checks == len(scored) == 6
    assert sorted(walk.driven) == sorted(DRIVEN), walk.driven

    # the admin's export holds every trial and every eye check
    admin = walk.browser.new_context(accept_downloads=True)
    walk.contexts.append(admin)
    apage = admin.new_page()
    sign_in(apage, station, "ada", "/admin")
    with apage.expect_download() as download:
        apage.get_by_test_id("export-all").click()
    archive = zipfile.ZipFile(download.value.path())
    exported = list(csv.DictReader(io.StringIO(archive.read("trials.csv").decode("utf-8"))))
    assert sorted(int(r["id"]) for r in exported) == sorted(t["id"] for t in trials)
    events = list(csv.DictReader(io.StringIO(archive.read("events.csv").decode("utf-8"))))
    starts = [e for e in events if e["type"] == "eye_check_start"]
    assert len(starts) == walk.eye_checks
    assert {int(e["trial_id"]) for e in starts} == {t["id"] for t in scored}
    shot(apage, "admin-after-the-study")
