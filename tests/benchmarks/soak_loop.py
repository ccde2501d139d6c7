"""Soak (`make soak`, not in CI, not in `make bench`): 30 minutes of the station at 1 kHz with a recorded
wire trial running and the foot pushing, then exact counts.

Prints each minute: the loop's last-minute figures and the resident memory of the station process and of
the control process (from /proc). At the end: the trial's sample rows in the database against the ticks
the loop says it recorded (they must be equal: nothing lost) and against its ticks while the run lasted.
`SOAK_S` shortens it (seconds).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path

from sqlalchemy import func, select

from app.db.models import SampleRow
from app.main import create_app
from app.settings import Settings
from tests.signin import station_client

log = logging.getLogger(__name__)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    seconds = float(os.environ.get("SOAK_S", "1800"))
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), viser_port=0, _env_file=None)
        with station_client(create_app(settings)) as c:
            t0 = time.monotonic()
            while not c.get("/api/health").json()["link"]["connected"] and time.monotonic() - t0 < 30:
                time.sleep(0.1)
            station = c.app.state.station
            child = getattr(getattr(station.teleop, "_proc", None), "pid", None)
            study = c.post("/api/studies", json={"name": "soak"}).json()["id"]
            sid = c.post(f"/api/studies/{study}/subjects", json={"code": "S01", "sex": "male"}).json()["id"]
            tid = c.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "pedal",
                                                             "phase": "practice"}).json()["id"]
            started = c.post(f"/api/trials/{tid}/run", json={})
            print(f"trial {tid} started: {started.status_code}", flush=True)
            recorded = 0
            t_start = time.monotonic()
            minute = 0
            k = 0
            while time.monotonic() - t_start < seconds:
                k += 1
                c.put("/api/virtual/foot", json={"fy": 3.0 if k % 2 else -3.0})
                time.sleep(0.8)
                c.put("/api/virtual/foot", json={"fy": 0.0})
                time.sleep(0.2)
                if time.monotonic() - t_start >= 60 * (minute + 1):
                    minute += 1
                    fig = c.get("/api/teleop/state").json()["figures"]["last_min"]
                    recorded += fig["ticks_recorded"]
                    rss = f"station {_rss_mb(os.getpid()):.0f} MB" + (f", control {_rss_mb(child):.0f} MB" if child else "")
                    print(f"minute {minute}: {fig['ticks_per_s']:.0f} ticks/s, missed {100 * fig['missed_fraction']:.2f}%, "
                          f"tick p99 {fig['tick_us_p99']} us, frame->arm p99 {fig['latency_ms_p99']} ms, "
                          f"watchdog stops {fig['late_stops']}, {rss}", flush=True)
            c.post("/api/teleop/stop")
            time.sleep(2.0)  # the run's last second closes (the figures count closed seconds)
            c.app.state.recorder.flush(30)
            totals = c.get("/api/teleop/state").json()["figures"]
            with c.app.state.sessionmaker() as s:
                rows = s.scalar(select(func.count()).select_from(SampleRow).where(SampleRow.trial_id == tid))
            print(f"\nsample rows in the database: {rows}; ticks the loop recorded (all seconds): "
                  f"{totals['ticks_recorded']}; equal: {rows == totals['ticks_recorded']}")
            print(f"trial: {c.get(f'/api/trials/{tid}').json().get('status')}")


if __name__ == "__main__":
    main()
