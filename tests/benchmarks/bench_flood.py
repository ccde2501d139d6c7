"""E-stop under a flood: how long an e-stop takes to reach the control loop while clients flood the server.

A real `python -m app` (thread loop, no 3D view). Three clients, each a process of its own, send
oversize (413) and invalid (422) bodies without pause, as in `tests/app/test_flood.py`: 10 MB,
chunked, a 900 kB array, 900 kB of broken JSON, an object holding a 900 kB array. Latency per e-stop =
the control tick that records the stop (its event's `t_ns`) − the instant the client sent the request (CLOCK_MONOTONIC is
shared by the processes), and the HTTP answer time beside it. The plain alternative in the same run is
the same e-stops on the idle server; the issue asks for p99 within 50 ms under flood.
"""

from __future__ import annotations

import multiprocessing as mp
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from tests.app.station_process import auth, station_process
from tests.app.test_flood import flood

ROUNDS = 60


def _estops(c: httpx.Client, rounds: int) -> tuple[np.ndarray, np.ndarray]:
    """(send -> control tick, send -> HTTP answer) in ms for `rounds` e-stops, each reset before the next."""
    to_loop, answered = [], []
    for _ in range(rounds):
        t0 = time.monotonic_ns()
        assert c.post("/api/teleop/estop").status_code == 200
        t1 = time.monotonic_ns()
        found = None
        deadline = time.monotonic() + 5
        while found is None and time.monotonic() < deadline:
            found = next((e for e in c.get("/api/teleop/events").json()
                          if e["kind"] == "safety_stop" and e.get("reason") == "estop" and e["t_ns"] >= t0), None)
        if found is None:
            raise RuntimeError("an e-stop never reached the control loop")
        to_loop.append((found["t_ns"] - t0) / 1e6)
        answered.append((t1 - t0) / 1e6)
        c.post("/api/teleop/estop/reset")
        deadline = time.monotonic() + 5
        while c.get("/api/teleop/state").json()["snapshot"]["safety"]["stopped"] and time.monotonic() < deadline:
            time.sleep(0.01)
    return np.asarray(to_loop), np.asarray(answered)


def _flooder(base: str, stop: Any, out: Any, headers: dict[str, str]) -> None:
    """One flooding client process: floods until `stop`, then reports its answers."""
    answers: dict[tuple[str, int], int] = {}
    httpx.get(f"{base}/api/health", headers=headers, timeout=30)
    out.put("ready")
    flood(base, stop, answers, threading.Lock(), headers)
    out.put(answers)


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench-flood-") as tmp, \
            station_process(Path(tmp), extra_env={"STATION_LOG_LEVEL": "warning"}) as (_proc, base), \
            httpx.Client(base_url=base, timeout=30, headers=auth(base)) as c:
        c.put("/api/teleop/interface", json={"interface": "buttons"})  # neutral buttons: resumes at once
        idle_loop, idle_http = _estops(c, ROUNDS)
        # the flooders are processes of their own, as separate clients are: in threads here they would
        # share this process's GIL with the e-stop client and slow its sends, not the server
        ctx = mp.get_context("spawn")
        stop, out = ctx.Event(), ctx.Queue()
        flooders = [ctx.Process(target=_flooder, args=(base, stop, out, auth(base)), daemon=True) for _ in range(3)]
        for f in flooders:
            f.start()
        for _ in flooders:
            assert out.get(timeout=60) == "ready"
        time.sleep(0.5)  # the flood is under way
        try:
            flood_loop, flood_http = _estops(c, ROUNDS)
        finally:
            stop.set()
            answers: dict[tuple[str, int], int] = {}
            for f in flooders:
                for key, n in out.get(timeout=60).items():
                    answers[key] = answers.get(key, 0) + n
                f.join(30)
    p = lambda a, q: float(np.percentile(a, q))  # noqa: E731
    print(f"{ROUNDS} e-stops each, idle and under a flood of {sum(answers.values())} bad bodies "
          f"({', '.join(f'{k} {s}: {n}' for (k, s), n in sorted(answers.items()))})")
    for name, loop, http in (("idle ", idle_loop, idle_http), ("flood", flood_loop, flood_http)):
        print(f"  {name}  send -> control tick  p50 {p(loop, 50):6.2f} ms  p99 {p(loop, 99):6.2f} ms  "
              f"max {loop.max():6.2f} ms   send -> answer p50 {p(http, 50):6.2f} ms  p99 {p(http, 99):6.2f} ms")
    print(f"  ratio flood/idle, send -> control tick: p50 {p(flood_loop, 50) / p(idle_loop, 50):.2f}x  "
          f"p99 {p(flood_loop, 99) / p(idle_loop, 99):.2f}x   (the issue's bound: p99 within 50 ms)")


if __name__ == "__main__":
    main()
