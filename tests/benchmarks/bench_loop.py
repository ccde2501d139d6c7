"""The control loop side by side: thread against process, each bare and under a full station's load.

Each of the four runs is `python -m app` with `STATION_ARM=sim` (`tests/app/station_process.py`: virtual
pedal at 1 kHz behind a pty, link, the 1 kHz control loop with pybullet's arm inside it, recorder), the virtual foot pushed left and right every second
(0.2 s of neutral between pushes, so the arm moves again after a watchdog stop), measured over 10 s (the station's `last_10s` figures). The load is what issue #12 measured:
the 3D view with one viser client, 20 `/ws/state` + 20 `/ws/live` websocket clients and 50 requests/s of
`GET /api/teleop/state`, all from a client process of their own. Beside each run a plain 1 kHz sleeper
(a bare `time.sleep` to absolute deadlines, in its own process) measures what the scheduler gives any
1 kHz loop at that moment: the ratio of the loop's missed fraction to the sleeper's says how much is
the loop's own. Figures: ticks/s, missed %, tick p99, frame -> arm p99, watchdog stops, websocket
messages/s per client (30 nominal), GET latency p50/p99.

`profile_tick()` (also run here) profiles the thread loop's tick with cProfile for 3 s, in this process.
"""

from __future__ import annotations

import asyncio
import cProfile
import io
import json
import multiprocessing as mp
import pstats
import statistics
import tempfile
import threading
import time
from pathlib import Path

import httpx

from tests.app.station_process import auth, free_port, station_process

WINDOW_S = 10.0
WS_CLIENTS = 20  # of each kind
GET_HZ = 50


def _sleeper(seconds: float, out: mp.Queue) -> None:
    """A plain 1 kHz loop: how late the scheduler wakes a process that asks for 1 ms sleeps."""
    period = 1_000_000
    late: list[int] = []
    missed = 0
    deadline = time.monotonic_ns()
    end = deadline + int(seconds * 1e9)
    while deadline < end:
        deadline += period
        now = time.monotonic_ns()
        if now > deadline:
            missed += 1
            continue
        time.sleep((deadline - now) / 1e9)
        late.append(time.monotonic_ns() - deadline)
    late.sort()
    n = len(late) or 1
    out.put({"missed_fraction": missed / max(missed + len(late), 1), "wake_us_p50": late[n // 2] / 1e3 if late else 0,
             "wake_us_p99": late[min(n - 1, int(n * 0.99))] / 1e3 if late else 0,
             "wake_us_p999": late[min(n - 1, int(n * 0.999))] / 1e3 if late else 0,
             "wake_us_max": late[-1] / 1e3 if late else 0})


async def _ws_client(url: str, counts: list[int], i: int, stop: float, headers: dict[str, str]) -> None:
    import websockets

    async with websockets.connect(url, max_size=None, additional_headers=headers) as ws:
        while time.monotonic() < stop:
            try:
                await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            counts[i] += 1


async def _getter(base: str, lat: list[float], stop: float, headers: dict[str, str]) -> None:
    async with httpx.AsyncClient(base_url=base, timeout=10, headers=headers) as c:
        t_next = time.monotonic()
        pending: set[asyncio.Task] = set()

        async def one() -> None:
            t0 = time.perf_counter()
            await c.get("/api/teleop/state")
            lat.append(time.perf_counter() - t0)

        while time.monotonic() < stop:
            t_next += 1 / GET_HZ
            pending.add(asyncio.create_task(one()))
            pending = {t for t in pending if not t.done()}
            await asyncio.sleep(max(0.0, t_next - time.monotonic()))
        await asyncio.gather(*pending, return_exceptions=True)


def _load(base: str, seconds: float, out: mp.Queue, headers: dict[str, str]) -> None:
    """The clients, in a process of their own: websockets on both routes and the GET stream."""
    ws = base.replace("http", "ws")
    state = [0] * WS_CLIENTS
    live = [0] * WS_CLIENTS
    lat: list[float] = []

    async def main() -> None:
        stop = time.monotonic() + seconds
        tasks = [_ws_client(f"{ws}/ws/state", state, i, stop, headers) for i in range(WS_CLIENTS)]
        tasks += [_ws_client(f"{ws}/ws/live", live, i, stop, headers) for i in range(WS_CLIENTS)]
        tasks.append(_getter(base, lat, stop, headers))
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())
    lat.sort()
    n = len(lat) or 1
    out.put({"ws_state_per_client": statistics.mean(state) / seconds, "ws_live_per_client": statistics.mean(live) / seconds,
             "get_ms_p50": lat[n // 2] * 1e3 if lat else None, "get_ms_p99": lat[min(n - 1, int(n * 0.99))] * 1e3 if lat else None,
             "gets": len(lat)})


def _viser_client(port: int, stop: threading.Event, rate_out: list[float]) -> None:
    """One browser-side viser client; on stop, the robot updates per second it received (SPEC §8: 30 Hz)."""
    from tests.viz.conftest import Recorder, _run_client, robot_update_rate_hz

    rec = Recorder(stop=stop)
    _run_client(f"ws://127.0.0.1:{port}", rec)
    try:
        rate_out.append(robot_update_rate_hz(rec.frames))
    except AssertionError:  # fewer than ten updates: the view did not keep up at all
        rate_out.append(0.0)


def measure(*, process: bool, loaded: bool) -> dict:
    ctx = mp.get_context("spawn")
    viser_port = free_port() if loaded else 0
    # the 1 kHz loop on pybullet's arm, thread against process (bench_arm_clock compares the arm's clock)
    env = {"STATION_CONTROL_PROCESS": str(process).lower(), "STATION_VISER_PORT": str(viser_port),
           "STATION_ARM": "sim"}
    # a shared machine under load may take minutes to start pybullet and the devices
    with tempfile.TemporaryDirectory() as tmp, station_process(Path(tmp), extra_env=env, start_timeout_s=300) as (_, base):
        http = httpx.Client(base_url=base, timeout=10, headers=auth(base))  # every route needs a sign-in
        stop_view = threading.Event()
        view_rate: list[float] = []
        viewer = threading.Thread(target=_viser_client, args=(viser_port, stop_view, view_rate), daemon=True)
        if loaded:
            viewer.start()
        time.sleep(2.0)  # the view and the clients settle before the window
        q: mp.Queue = ctx.Queue()
        procs = [ctx.Process(target=_sleeper, args=(WINDOW_S + 1, q))]
        if loaded:
            procs.append(ctx.Process(target=_load, args=(base, WINDOW_S + 1, q, auth(base))))
        for p in procs:
            p.start()
        t_end = time.monotonic() + WINDOW_S + 1.5
        k = 0
        while time.monotonic() < t_end:
            k += 1
            http.put("/api/virtual/foot", json={"fx": 6.0 if k % 2 else -6.0})
            time.sleep(0.8)
            http.put("/api/virtual/foot", json={"fx": 0.0})  # neutral: after a watchdog stop the arm goes on
            time.sleep(0.2)
        fig = http.get("/api/teleop/state").json()["figures"]
        results = [q.get(timeout=60) for _ in procs]
        for p in procs:
            p.join(10)
        stop_view.set()
        if loaded:
            viewer.join(5)
        http.put("/api/virtual/foot", json={"fx": 0.0})
    out = dict(fig["last_10s"])
    add_clients(out, view_rate, results)
    return out


def add_clients(row: dict, view_rate: list[float], results: list[dict]) -> None:
    """Into a run's row: the viser client's update rate, the sleeper's and the load clients' figures."""
    if view_rate:
        row["view_updates_per_s"] = view_rate[0]
    for r in results:
        if "wake_us_p50" in r:
            row.update({f"sleeper_{k}": v for k, v in r.items()})
        else:
            row.update(r)


def profile_tick(seconds: float = 3.0) -> str:
    """cProfile of the thread loop's tick (the control thread only), the foot pushed so the arm moves."""
    from app.settings import Settings
    from app.station import Station

    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        station = Station(Settings(data_dir=Path(tmp), viser_port=0, control_process=False, arm="sim", _env_file=None))
        station.start()
        try:
            t0 = time.monotonic()
            while not (station.pedal and station.pedal.connected) and time.monotonic() - t0 < 15:
                time.sleep(0.05)
            station.virtual["pedal"].command(wrench=[6.0, 0.0, 0.0, 0.0])
            loop = station.teleop
            started = threading.Event()

            def hook() -> None:
                if not started.is_set():
                    prof.enable()  # in the control thread: cProfile follows the thread it was enabled in
                    started.set()

            loop._pre_tick = hook
            started.wait(5)
            time.sleep(seconds)
            loop._pre_tick = None
            loop._call(lambda arm: prof.disable())
        finally:
            station.stop()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(12)
    return buf.getvalue()


def main() -> None:
    import os

    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(other users of the machine count: the sleeper column shows what the scheduler gave)")
    rows = {}
    for process in (False, True):
        for loaded in (False, True):
            name = f"{'process' if process else 'thread'} {'loaded' if loaded else 'bare'}"
            rows[name] = measure(process=process, loaded=loaded)
            print(f"{name}: {json.dumps(rows[name], default=float)}", flush=True)
    print(f"\n{'condition':16s} {'ticks/s':>8s} {'missed':>7s} {'tick p99':>9s} {'f->arm p99':>11s} "
          f"{'wdog':>5s} {'ws/s st':>8s} {'ws/s lv':>8s} {'view/s':>7s} {'GET p50':>8s} {'GET p99':>8s} {'sleeper missed':>15s} "
          f"{'wake p99':>9s}")
    for name, f in rows.items():
        def v(key: str, fmt: str, scale: float = 1.0, f: dict = f) -> str:
            x = f.get(key)
            return "-" if x is None else format(x * scale, fmt)
        print(f"{name:16s} {v('ticks_per_s', '8.0f')} {v('missed_fraction', '6.2f', 100)}% {v('tick_us_p99', '7.0f')}us "
              f"{v('latency_ms_p99', '9.2f')}ms {v('late_stops', '5.0f')} {v('ws_state_per_client', '8.1f')} "
              f"{v('ws_live_per_client', '8.1f')} {v('view_updates_per_s', '7.1f')} {v('get_ms_p50', '6.1f')}ms {v('get_ms_p99', '6.1f')}ms "
              f"{v('sleeper_missed_fraction', '14.2f', 100)}% {v('sleeper_wake_us_p99', '7.0f')}us")
    for name, f in rows.items():
        mine, plain = f.get("missed_fraction", 0.0), f.get("sleeper_missed_fraction", 0.0)
        print(f"  {name}: missed {100 * mine:.2f}% vs a plain 1 kHz sleeper's {100 * plain:.2f}% in the same seconds")
    print("\nhow late the ticks started (the watchdog's input) against a plain sleeper's wake-up lateness:")
    print(f"{'condition':16s} {'late p50':>9s} {'p99':>7s} {'p99.9':>7s} {'max':>7s} {'wdog':>5s} | "
          f"{'sleeper p99':>11s} {'p99.9':>7s} {'max':>7s}")
    for name, f in rows.items():
        def ms(key: str, f: dict = f) -> str:
            x = f.get(key)
            return "      -" if x is None else f"{x:7.2f}"
        def us(key: str, f: dict = f) -> str:
            x = f.get(key)
            return "      -" if x is None else f"{x / 1e3:7.2f}"
        print(f"{name:16s} {ms('late_ms_p50')}ms {ms('late_ms_p99')} {ms('late_ms_p999')} {ms('late_ms_max')} "
              f"{f.get('late_stops', 0):5.0f} |     {us('sleeper_wake_us_p99')} {us('sleeper_wake_us_p999')} "
              f"{us('sleeper_wake_us_max')}  (ms)")
    from app.control.ratelaw import DEFAULT_MAX_SPEED
    v = float(sum(c * c for c in DEFAULT_MAX_SPEED[:3]) ** 0.5)
    print(f"at the rate law's top speed ({v:.1f} mm/s, all three axes at once) the arm travels "
          + ", ".join(f"{v * b / 1e3:.2f} mm in {b} ms" for b in (5, 10, 20, 50, 100)))
    print("\nwhere the tick's time goes (thread loop, cProfile, tottime):")
    print(profile_tick())


if __name__ == "__main__":
    main()
