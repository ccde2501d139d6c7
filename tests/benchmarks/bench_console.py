"""What the console costs the machine in Chromium without a GPU, with its view as 3D and as the plan.

Issue 22: on this 2-core machine with no GPU (WebGL drawn by SwiftShader) the console with viser's 3D
scene drew about 2 frames a second, Chromium's GPU process took 81 % of a core, and a click on the e-stop
took 3.5 s to show as latched. The console now draws a 2D plan view when WebGL is software. Here, in one
run, a real station (uvicorn, the virtual devices, the loop on the default virtual controller) and
Debian's Chromium with the console of one subject open during a recorded peg trial on the buttons (a
button held, so the arm and the view keep moving), once with the view in 3D (what the console showed
before, the plain alternative) and once as the plan:

- Chromium's CPU: utime + stime of all its processes from /proc over WINDOW_S, in % of one core;
- click -> answer: the e-stop button clicked on the page, to the loop's snapshot saying latched
  (`/api/teleop/state`, polled) and to the page showing it (the body's `estopped` class), p50 / p95 /
  max over CLICKS clicks (the e-stop released by the API between them);
- the plan view's redraws per second (its canvas counts them).

Nothing asserts on time; the figure is the ratio plan / 3D.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import httpx

from app.settings import Settings
from tests.app.conftest import free_port
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, serve, sign_in

WINDOW_S = 15.0
CLICKS = 12
TICK = os.sysconf("SC_CLK_TCK")


def _chromium_cpu_s() -> float:
    """utime + stime of every Chromium process alive now (only this benchmark's browser runs)."""
    total = 0.0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            exe = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0", 1)[0]
            if not exe.startswith(b"/usr/lib/chromium/"):
                continue
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # ended meanwhile
        total += (int(fields[11]) + int(fields[12])) / TICK
    return total


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def _measure(browser, station, mode: str) -> dict:
    api = station.client()
    study = api.post("/api/studies", json={"name": f"console bench {mode} {time.monotonic_ns()}"}).json()
    sid = api.post(f"/api/studies/{study['id']}/subjects", json={"code": "B01", "sex": "female"}).json()["id"]
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.add_init_script(f"localStorage.setItem('station.viewMode', '{mode}')")
    page = context.new_page()
    sign_in(page, station, "ana", "/experimenter")
    page.goto(f"{station.base}/experimenter/subjects/{sid}")
    if mode == "3d":
        page.frame_locator("[data-testid=view-3d]").locator("canvas").first.wait_for(timeout=120_000)
    else:
        page.wait_for_function("Number(document.querySelector('[data-testid=view-plan]').dataset.draws || 0) > 0")
    tid = api.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                       "phase": "practice"}).json()["id"]
    assert api.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    api.put("/api/teleop/button-level", json={"level": 0})  # 10 mm/s: the arm keeps moving for the window
    api.put("/api/virtual/buttons", json={"mask": 0b1000})  # right, held
    draws0 = int(page.get_by_test_id("view-plan").get_attribute("data-draws") or 0)
    cpu0, t0 = _chromium_cpu_s(), time.monotonic()
    page.wait_for_timeout(WINDOW_S * 1000)
    cpu1, t1 = _chromium_cpu_s(), time.monotonic()
    draws1 = int(page.get_by_test_id("view-plan").get_attribute("data-draws") or 0)

    to_loop, to_page = [], []
    for _ in range(CLICKS):
        start = time.monotonic()
        page.get_by_test_id("estop").click()
        while not api.get("/api/teleop/state").json()["snapshot"]["safety"]["estop"]:
            time.sleep(0.002)
        to_loop.append(time.monotonic() - start)
        page.wait_for_function("document.body.classList.contains('estopped')", polling=5)
        to_page.append(time.monotonic() - start)
        api.post("/api/teleop/estop/reset")
        page.wait_for_function("!document.body.classList.contains('estopped')", polling=20)
        page.wait_for_timeout(300)
    api.put("/api/virtual/buttons", json={"mask": 0})
    api.post("/api/teleop/stop")
    context.close()
    span = t1 - t0
    return {"cpu_pct": 100.0 * (cpu1 - cpu0) / span, "plan_draws_per_s": (draws1 - draws0) / span,
            "loop_ms": [1000 * v for v in to_loop], "page_ms": [1000 * v for v in to_page]}


def main() -> None:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", viser_port=free_port(), _env_file=None)
        station_iter = serve(settings)
        station = next(station_iter)
        try:
            deadline = time.monotonic() + 60
            while httpx.get(station.base + "/view/", headers=station.headers(), timeout=10).status_code != 200:
                assert time.monotonic() < deadline, "the 3D view never answered"
                time.sleep(0.2)
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
                try:
                    figures = {mode: _measure(browser, station, mode) for mode in ("3d", "plan")}
                finally:
                    browser.close()
        finally:
            next(station_iter, None)
    print(f"console in Chromium without a GPU, a recorded peg trial moving, {WINDOW_S:.0f} s each, "
          f"{CLICKS} e-stop clicks (load {os.getloadavg()[0]:.1f}):")
    for mode, f in figures.items():
        print(f"  {mode:4s}: Chromium {f['cpu_pct']:5.1f} % of a core; plan redraws {f['plan_draws_per_s']:4.1f}/s; "
              f"click -> loop latched p50 {statistics.median(f['loop_ms']):6.0f} ms p95 {_pct(f['loop_ms'], 0.95):6.0f} "
              f"max {max(f['loop_ms']):6.0f}; -> page shows it p50 {statistics.median(f['page_ms']):6.0f} ms "
              f"p95 {_pct(f['page_ms'], 0.95):6.0f}")
    a, b = figures["3d"], figures["plan"]
    print(f"  plan / 3D: CPU {b['cpu_pct'] / a['cpu_pct']:.2f}x, click -> page p95 "
          f"{_pct(b['page_ms'], 0.95) / _pct(a['page_ms'], 0.95):.2f}x")


if __name__ == "__main__":
    main()
