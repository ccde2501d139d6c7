"""One subject of experiments/tiny.json from sign-in to `done` in the experimenter's console, in Chromium.

The experimenter's browser performs every step the protocol card shows; the virtual pedal is scripted during
the captures (the push the card asks for); the virtual operator of app/demo.py drives the arm through
the station's own input path (virtual device -> pty -> link -> mapping -> rate law -> arm) so the task's
scoring ends each trial; an observer in a second browser context posts an eye check in every trial. The
admin's export then holds every trial and eye check.
"""

from __future__ import annotations

import csv
import io
import threading
import time
import zipfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import httpx
import numpy as np
import pytest

from app.api.runs import active_mapping
from app.control.ratelaw import ForceRateConfig
from app.demo import ButtonHand, OperatorConfig, PedalHand, PegOperator, WireOperator
from app.settings import Settings
from hardware.virtual.script import DIRECTION_WRENCH
from tests.web.conftest import serve, shot, sign_in

REPO = Path(__file__).resolve().parents[2]
STEP_TIMEOUT_S = 300.0  # one trial on a loaded 2-core machine


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[object]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("tiny") / "data", viser_port=0,
                        study_file=REPO / "experiments" / "tiny.json", _env_file=None)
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
            time.sleep(period)


def _api(station, method: str, path: str, role: str = "experimenter", **kw) -> httpx.Response:
    response = httpx.request(method, station.base + path, headers=station.headers(role), timeout=60, **kw)
    assert response.status_code < 400, (path, response.text)
    return response


def _next(station, sid: int) -> dict:
    return _api(station, "GET", f"/api/subjects/{sid}/next-action").json()["action"]


def _key(a: dict) -> tuple:
    return tuple(a.get(k) for k in ("kind", "day", "step", "direction", "rep", "round", "trial_index", "task",
                                     "interface", "phase", "started_at", "part"))


def _wait_change(station, sid: int, before: dict, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        a = _next(station, sid)
        if _key(a) != _key(before):
            return a
        assert time.monotonic() < deadline, f"the step did not advance: {before['kind']} {before['instruction']}"
        time.sleep(0.2)


def _foot(station, wrench) -> None:
    _api(station, "PUT", "/api/virtual/foot", json=dict(zip(("fx", "fy", "m", "pitch"), map(float, wrench), strict=True)))


def test_one_subject_of_the_tiny_study_from_sign_in_to_done(browser, station) -> None:
    exp = browser.new_context(viewport={"width": 1280, "height": 800})
    page = exp.new_page()
    page_errors: list[str] = []
    page.on("pageerror", lambda exc: page_errors.append(str(exc)))
    page.on("dialog", lambda dialog: dialog.accept())  # the reason asked when the diagonals are skipped
    obs = browser.new_context(viewport={"width": 1024, "height": 768}, has_touch=True)
    tablet = obs.new_page()
    sign_in(tablet, station, "obi", "/observer")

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

    primary = page.get_by_test_id("primary-action")
    kinds: list[str] = []
    eye_checks = 0
    shots: set[str] = set()
    action = _next(station, sid)
    for _ in range(400):
        if action["kind"] == "done":
            break
        kind = action["kind"]
        kinds.append(kind)
        if kind != "wait_trial_running":  # (a practice's own countdown keeps its card until it ends)
            try:
                page.wait_for_function("a => document.getElementById('pa-instruction').textContent === a",
                                       arg=action["instruction"], timeout=30000)
            except Exception as exc:
                shot(page, "console-stuck")
                raise AssertionError(f"the card shows {page.inner_text('#pa-instruction')!r}, not {kind}: "
                                     f"{action['instruction']!r}; errors: {page.inner_text('#errors')!r}; "
                                     f"steps so far {kinds}") from exc
        if kind not in shots:
            shots.add(kind)
            shot(page, f"console-{kind}")
        if kind == "dominant_leg":
            page.get_by_test_id({"kick": "kick-right", "self_report": "self-right"}.get(action["step"], "backup-right")).click()
        elif kind == "capture" and action["optional"]:
            page.get_by_test_id("skip-diagonals").click()
        elif kind == "capture":
            primary.click()
            countdown = page.locator("#pa-countdown")
            if action["direction"] != "rest":
                page.wait_for_function("document.getElementById('pa-countdown').dataset.phase === 'ready'")
                _foot(station, DIRECTION_WRENCH[action["direction"]])  # the subject pushes as asked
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
            page.wait_for_timeout(int(1000 * float(action["duration_s"] or 0)))
            page.get_by_text("End the break").click()
        elif kind == "practice":
            primary.click()  # the practice runs on the loop for its seconds, then ends itself
        elif kind == "trial":
            primary.click()
            deadline = time.monotonic() + 30
            while station.app.state.station.teleop.snapshot().get("run") is None:
                assert time.monotonic() < deadline, f"the trial did not start on the loop: {page_errors}"
                time.sleep(0.05)
            operator = Operator(station, action, sid)
            operator.start()
            # the observer sees the trial and marks one look at the foot: start, then stop
            tablet.wait_for_function("document.querySelector('[data-testid=observer-trial]').textContent.includes('Trial')")
            tablet.get_by_test_id("eye-check").tap()
            tablet.wait_for_timeout(400)
            tablet.get_by_test_id("eye-check").tap()
            tablet.wait_for_function("document.querySelector('[data-testid=pending-count]').textContent === '0'")
            eye_checks += 1
            if eye_checks == 1:
                shot(tablet, "observer-during-trial")
                page.wait_for_timeout(800)
                shot(page, "console-trial-running")
            operator.join(STEP_TIMEOUT_S)
            operator.stop_now.set()
            assert operator.error is None, operator.error
        elif kind == "questionnaire":
            for item in ("Q1", "Q2", "Q3", "Q4", "Q5", "Q6"):
                page.locator(f'input[name="{item}"]').first.check()
            primary.click()
        elif kind == "wait_trial_running":
            pass  # a practice or trial still running: its own end moves the protocol on
        else:  # start_day, end_of_day, fit_mapping: one button each
            primary.click()
        action = _wait_change(station, sid, action, timeout=STEP_TIMEOUT_S)
    assert action["kind"] == "done", kinds
    assert page_errors == [], page_errors
    page.wait_for_function("document.getElementById('pa-head').textContent === 'Protocol complete'")
    shot(page, "console-done")
    assert {"start_day", "dominant_leg", "capture", "button_round", "fit_mapping", "practice", "trial", "break",
            "questionnaire", "end_of_day"} <= set(kinds)

    trials = _api(station, "GET", f"/api/subjects/{sid}/trials").json()
    scored = [t for t in trials if t["phase"] != "practice"]
    assert all(t["status"] in ("completed", "failed") for t in trials), [t["status"] for t in trials]
    assert sum(t["eye_checks_count"] for t in scored) == eye_checks == len(scored)

    # the admin's export holds every trial and every eye check
    admin = browser.new_context(accept_downloads=True)
    apage = admin.new_page()
    sign_in(apage, station, "ada", "/admin")
    with apage.expect_download() as download:
        apage.get_by_test_id("export-all").click()
    archive = zipfile.ZipFile(download.value.path())
    exported = list(csv.DictReader(io.StringIO(archive.read("trials.csv").decode("utf-8"))))
    assert sorted(int(r["id"]) for r in exported) == sorted(t["id"] for t in trials)
    events = list(csv.DictReader(io.StringIO(archive.read("events.csv").decode("utf-8"))))
    starts = [e for e in events if e["type"] == "eye_check_start"]
    assert len(starts) == eye_checks
    assert {int(e["trial_id"]) for e in starts} == {t["id"] for t in scored}
    shot(apage, "admin-after-the-study")
    for context in (exp, obs, admin):
        context.close()
