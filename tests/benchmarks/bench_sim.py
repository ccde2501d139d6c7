"""Figures for the simulated arm: cost of one control tick and the jitter of a 1 kHz loop (SPEC §8).

Why: pybullet holds the GIL during every call and the station runs web and viser threads beside the
control thread, so the question is not only "how many µs is a tick" but "does a 1 kHz absolute-deadline
loop still make its deadlines while other Python threads are busy". Figures are printed, never asserted:

1. µs per ``ArmSim.step`` (DLS + one pybullet joint reset + the contact query) with the peg board and
   with the wire board, against the plain numpy-only ``DLSController.step`` measured in the same run.
2. Ticks per second achievable back to back.
3. A 1 kHz absolute-deadline loop stepping an ArmSim in a thread for 5 s, with the main thread idle and
   then busy in pure Python (at the default GIL switch interval and at 0.2 ms), and the same loop in a
   child process beside the busy main process (no shared GIL: the plain alternative). A deadline is
   missed when a tick has not finished by the start of the next period (skipped periods count too).

Run: ``python -m tests.benchmarks.bench_sim`` (or ``make bench``).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import statistics
import sys
import threading
import time

import numpy as np

from app.sim.arm import ArmSim, DLSController
from app.sim.boards import load_peg_board, load_wire_boards

logger = logging.getLogger(__name__)

PERIOD_S = 0.001  # SPEC §8: 1 kHz control tick
LOOP_S = 5.0


def _per_tick_us(fn: object, n: int) -> float:
    f = fn  # type: ignore[assignment]
    for _ in range(200):  # warm caches and numpy dispatch
        f()  # type: ignore[operator]
    best = float("inf")
    for _ in range(3):  # best of 3 batches: the machine is shared, the minimum is the tick's own cost
        t0 = time.perf_counter()
        for _ in range(n):
            f()  # type: ignore[operator]
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def _tick_costs(n: int = 3000) -> dict[str, float]:
    spec = load_peg_board()
    board = spec.board(0)
    out: dict[str, float] = {}
    with ArmSim(tool="pin") as sim:
        sim.load_board(board)
        # Hover 0.5 mm beside the tallest peg so the closest-point query has contacts to report.
        peg = board.pegs[0]
        sim.reset(tcp_mm=(peg.x_mm - spec.peg_diameter_mm / 2 - sim.tools.pin.diameter_mm / 2 - 0.5, peg.y_mm, 40.0))
        cmd = np.array([0.0, 0.0, 0.0, 0.0])
        out["ArmSim.step, peg board"] = _per_tick_us(lambda: sim.step(cmd, PERIOD_S), n)
        ctl = DLSController(sim.config, sim.tools.T_flange_tcp("pin"))
        ctl.set_q(sim.q)
        v = np.zeros(3)
        out["DLSController.step (numpy only)"] = _per_tick_us(lambda: ctl.step(v, 0.0, PERIOD_S), n)
    wire = load_wire_boards()["w120x70"]
    with ArmSim(tool="ring") as sim:
        sim.load_board(wire)
        sim.reset(tcp_mm=wire.points_mm[len(wire.points_mm) // 2])
        out["ArmSim.step, wire board"] = _per_tick_us(lambda: sim.step(cmd, PERIOD_S), n)
    return out


def _busy(stop: threading.Event) -> int:
    """Pure-Python work that wants the GIL all the time (like a busy web or viser thread)."""
    n = 0
    while not stop.is_set():
        s = 0
        for i in range(2000):
            s += i * i
        n += 1
    return n


def _run_loop(duration_s: float, ready: threading.Event | None = None) -> dict[str, float]:
    """Step an ArmSim at 1 kHz by absolute deadlines for ``duration_s``; the loop a station would run."""
    with ArmSim(tool="pin") as sim:
        sim.load_board(load_peg_board().board(0))
        if ready is not None:
            ready.set()
        cmd = np.array([5.0, 0.0, 0.0, 0.0])
        lateness: list[float] = []
        ticks = missed = skipped_total = 0
        t0 = time.perf_counter()
        end = t0 + duration_s
        k = 1
        while True:
            deadline = t0 + k * PERIOD_S
            if deadline > end:
                break
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            start = time.perf_counter()
            sim.step(cmd, PERIOD_S)
            done = time.perf_counter()
            lateness.append(start - deadline)
            ticks += 1
            if done > deadline + PERIOD_S:
                missed += 1
                # Absolute deadlines: skip the periods already lost instead of bursting to catch up.
                skipped = max(int((done - deadline) // PERIOD_S) - 1, 0)
                k += skipped
                missed += skipped
                skipped_total += skipped
            k += 1
    lat_us = sorted(x * 1e6 for x in lateness)
    return {
        "ticks": ticks,
        "missed_pct": 100.0 * missed / max(ticks + skipped_total, 1),
        "late_p50_us": statistics.median(lat_us),
        "late_p99_us": lat_us[int(0.99 * (len(lat_us) - 1))],
        "late_max_us": lat_us[-1],
    }


def _child(duration_s: float, out: mp.Queue) -> None:  # type: ignore[type-arg]
    out.put(_run_loop(duration_s))


def _deadline_loop(duration_s: float, *, busy_main: bool, switch_interval_s: float | None,
                   process: bool = False) -> dict[str, float]:
    result: dict[str, float] = {}
    stop = threading.Event()
    if process:
        ctx = mp.get_context("spawn")
        q: mp.Queue = ctx.Queue()  # type: ignore[type-arg]
        child = ctx.Process(target=_child, args=(duration_s, q), name="control")
        child.start()

        def collect() -> None:  # blocks in C on the queue, so it barely competes for the GIL
            result.update(q.get())
            stop.set()

        waiter = threading.Thread(target=collect, name="collect")
        waiter.start()
        if busy_main:
            _busy(stop)
        waiter.join()
        child.join()
        return result
    ready = threading.Event()

    def control() -> None:
        result.update(_run_loop(duration_s, ready))
        stop.set()

    old = sys.getswitchinterval()
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    try:
        th = threading.Thread(target=control, name="control")
        th.start()
        ready.wait()
        if busy_main:
            _busy(stop)
        th.join()
    finally:
        sys.setswitchinterval(old)
    return result


def main() -> None:
    costs = _tick_costs()
    plain = costs["DLSController.step (numpy only)"]
    print("== ArmSim tick cost (best of 3 batches of 3000 ticks) ==")
    for name, us in costs.items():
        print(f"{name:36s} {us:8.1f} µs/tick  {1e6 / us:8.0f} ticks/s  ratio to numpy-only DLS {us / plain:5.2f}")
    print(f"== 1 kHz absolute-deadline loop in a thread, {LOOP_S:.0f} s each ==")
    print(f"default GIL switch interval: {sys.getswitchinterval() * 1e3:.1f} ms")
    cases = [
        ("thread, main idle", False, None, False),
        ("thread, main busy, default switch", True, None, False),
        ("thread, main busy, switch 0.2 ms", True, 0.0002, False),
        ("child process, main busy", True, None, True),
    ]
    for label, busy, sw, proc in cases:
        r = _deadline_loop(LOOP_S, busy_main=busy, switch_interval_s=sw, process=proc)
        print(
            f"{label:34s} ticks {r['ticks']:6.0f}  missed {r['missed_pct']:6.2f} %  "
            f"start lateness p50 {r['late_p50_us']:7.1f} µs  p99 {r['late_p99_us']:8.1f} µs  max {r['late_max_us']:8.1f} µs"
        )


if __name__ == "__main__":
    main()
