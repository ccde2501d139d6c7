"""The control tick with the 3D view and a websocket client attached, against the bare loop.

Both runs are the whole station (`create_app`: virtual pedal process at 1 kHz behind a pty, link, control
loop with pybullet), with the virtual foot pushing so the arm moves. The loaded run adds the viser
server with a real websocket client reading its scene updates and a `/ws/state` client at 30 Hz; the
plain run has neither. Figures: ticks/s, missed deadlines, tick time, frame arrival -> arm target updated.
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from pathlib import Path

from app.main import create_app
from app.settings import Settings
from tests.signin import WS_BASE, station_client

WINDOW_S = 10.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _measure(*, attached: bool) -> dict:
    viser_port = _free_port() if attached else 0
    settings = Settings(data_dir=Path(tempfile.mkdtemp()), viser_port=viser_port, _env_file=None)
    with station_client(create_app(settings)) as client:
        t0 = time.monotonic()
        while not client.get("/api/health").json()["link"]["connected"] and time.monotonic() - t0 < 15:
            time.sleep(0.05)
        time.sleep(1.0)
        teleop = client.app.state.station.teleop
        from tests.viz.conftest import Recorder, _run_client

        viewer = Recorder()
        threads = []
        ws_msgs = 0
        if attached:
            for _ in range(10):  # the view process may still be starting its server
                threads = [threading.Thread(target=_run_client, args=(f"ws://127.0.0.1:{viser_port}", viewer),
                                            daemon=True)]
                threads[0].start()
                if viewer.replay_done.wait(3.0):
                    break
                viewer.error.clear()
        # push back and forth so the arm keeps moving for the whole window
        teleop.reset_figures()
        t_end = time.monotonic() + WINDOW_S
        k = 0
        if attached:
            with client.websocket_connect(WS_BASE + "/ws/state") as ws:
                while time.monotonic() < t_end:
                    if ws_msgs % 30 == 0:
                        k += 1
                        client.put("/api/virtual/foot", json={"fx": 6.0 if k % 2 else -6.0})
                    ws.receive_json()
                    ws_msgs += 1
        else:
            while time.monotonic() < t_end:
                k += 1
                client.put("/api/virtual/foot", json={"fx": 6.0 if k % 2 else -6.0})
                time.sleep(1.0)
        fig = teleop.figures()
        frames = [t for t, _ in viewer.frames if t >= time.perf_counter() - WINDOW_S]
        viewer.stop.set()
        for t in threads:
            t.join(2)
    fig["ws_state_hz"] = ws_msgs / WINDOW_S
    fig["viser_msgs_per_s"] = len(frames) / WINDOW_S
    return fig


def main() -> None:
    plain = _measure(attached=False)
    loaded = _measure(attached=True)
    for name, f in (("bare loop", plain), ("view + websockets", loaded)):
        print(f"{name:18s} {f['ticks_per_s']:7.1f} ticks/s  missed {100 * f['missed_fraction']:5.2f}%  "
              f"tick p50 {f['tick_us_p50']:6.0f} us p99 {f['tick_us_p99']:6.0f} us  "
              f"frame->arm p50 {f['latency_ms_p50']:.3f} ms p99 {f['latency_ms_p99']:.3f} ms")
    print(f"  /ws/state {loaded['ws_state_hz']:.1f} Hz, viser frames to the client "
          f"{loaded['viser_msgs_per_s']:.1f}/s")
    print(f"  ratio view+ws / bare: ticks/s {loaded['ticks_per_s'] / plain['ticks_per_s']:.2f}x, "
          f"latency p99 {loaded['latency_ms_p99'] / max(plain['latency_ms_p99'], 1e-9):.2f}x")


if __name__ == "__main__":
    main()
