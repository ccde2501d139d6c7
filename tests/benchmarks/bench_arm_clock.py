"""The loop clocked by the arm against the 1 kHz loop, side by side, bare and under a full station's load.

Four runs of `python -m app` (`tests/app/station_process.py`, the control loop in its own process, virtual
pedal at 1 kHz behind a pty), the virtual foot pushed left and right every second as in bench_loop:

- **1 kHz**: ``STATION_ARM=sim``, the earlier design: pybullet's IRB120 inside the loop, a tick every 1 ms;
- **virtual arm**: ``STATION_ARM=virtual``, the default: the virtual controller (its own process, pybullet
  and the board, counted in the station's CPU) sends EGM every 4 ms and the loop answers each message;
- **arm-clocked**: ``STATION_ARM=egm``: the robot side is `tests.hardware.egm_peer` in a process of its
  own, sending an EgmRobot message every 4 ms by its own clock (as an IRC5 does, answered or not); the
  loop answers each one. Its CPU is the IRC5's on a real bench and is not counted.

A fifth run measures the default station at rest (nothing pushed, no client, no trial) for the CPU of each
of its processes.

The load is bench_loop's (issue #12): the 3D view with one viser client, 20 `/ws/state` + 20 `/ws/live`
websocket clients and 50 GET/s of `/api/teleop/state`, from a client process. Figures per run: loop ticks/s,
missed % (1 kHz: a tick past its deadline; arm-clocked: an answer later than one 4 ms cycle after its
message was read, or a message superseded unanswered), tick p50/p99 (arm-clocked: message -> answer),
messages the robot sent and got no answer to, pedal frames reaching the loop per second, websocket
messages per client and GET p50, and the CPU of each of the station's processes over the window (% of
one core, from /proc). Beside each run the plain 1 kHz sleeper of bench_loop says what the scheduler gave.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

from tests.app.station_process import REPO, auth, free_port, station_process
from tests.benchmarks.bench_loop import WINDOW_S, _load, _sleeper, _viser_client, add_clients

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _home_joints() -> str:
    """The joints of the station's home pose with the pin, where the 1 kHz runs' arm starts too."""
    import numpy as np

    from app.sim.boards import load_tools
    from app.sim.kinematics import ArmConfig, DLSController

    ctl = DLSController(ArmConfig(), load_tools().T_flange_tcp("pin"))
    return ",".join(f"{v:.12f}" for v in ctl.solve_ik(np.asarray(ArmConfig().home_tcp_mm), 0.0))


def _tree(root: int) -> dict[int, str]:
    """pid -> short name of `root` and every process under it."""
    parents: dict[int, int] = {}
    names: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
        args = [a.decode(errors="replace") for a in cmd if a]
        names[int(d.name)] = _short(args)
    out = {root: names.get(root, "station")}
    grew = True
    while grew:
        grew = False
        for pid, ppid in parents.items():
            if ppid in out and pid not in out:
                out[pid] = names.get(pid, "?")
                grew = True
    return out


def _short(args: list[str]) -> str:
    if "-m" in args:
        i = args.index("-m")
        return " ".join(args[i + 1:i + 3])
    if any("multiprocessing" in a for a in args):
        return "control process"
    return " ".join(a.rsplit("/", 1)[-1] for a in args[:2])


def _cpu_ticks(pids: dict[int, str]) -> dict[int, int]:
    out = {}
    for pid in pids:
        try:
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[pid] = int(f[11]) + int(f[12])  # utime + stime
    return out


def at_rest(seconds: float = 10.0) -> dict[str, float]:
    """CPU per process (% of one core) of the default station doing nothing, after it settled."""
    with tempfile.TemporaryDirectory() as tmp, station_process(Path(tmp), extra_env={"STATION_VISER_PORT": str(free_port())},
                                                               start_timeout_s=300) as (proc, _):
        time.sleep(3.0)
        pids = _tree(proc.pid)
        cpu0, t0 = _cpu_ticks(pids), time.monotonic()
        time.sleep(seconds)
        cpu1, t1 = _cpu_ticks(pids), time.monotonic()
    out: dict[str, float] = {}
    for pid, name in pids.items():
        if pid in cpu0 and pid in cpu1:
            out[name] = out.get(name, 0.0) + 100.0 * (cpu1[pid] - cpu0[pid]) / CLK_TCK / (t1 - t0)
    return out


def measure(*, arm: str, loaded: bool) -> dict:
    ctx = mp.get_context("spawn")
    viser_port = free_port() if loaded else 0
    egm_port = _free_udp_port()
    env = {"STATION_CONTROL_PROCESS": "true", "STATION_VISER_PORT": str(viser_port), "STATION_ARM": arm,
           "STATION_ARM_PORT": str(egm_port), "STATION_BUTTONS_PORT": "none"}
    with tempfile.TemporaryDirectory() as tmp, station_process(Path(tmp), extra_env=env, start_timeout_s=300) as (proc, base):
        http = httpx.Client(base_url=base, timeout=10, headers=auth(base))
        peer = None
        if arm == "egm":
            cycles = int((WINDOW_S + 6.0) / 0.004)
            peer = subprocess.Popen([sys.executable, "-m", "tests.hardware.egm_peer", "--port", str(egm_port),
                                     "--cycles", str(cycles), "--pace", "clock", "--q0=" + _home_joints()],
                                    cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
        stop_view = threading.Event()
        view_rate: list[float] = []
        viewer = threading.Thread(target=_viser_client, args=(viser_port, stop_view, view_rate), daemon=True)
        if loaded:
            viewer.start()
        time.sleep(3.0)  # the view, the clients and the robot side settle before the window
        http.get("/api/teleop/state")
        q: mp.Queue = ctx.Queue()
        procs = [ctx.Process(target=_sleeper, args=(WINDOW_S + 1, q))]
        if loaded:
            procs.append(ctx.Process(target=_load, args=(base, WINDOW_S + 1, q, auth(base))))
        for p in procs:
            p.start()
        pids = _tree(proc.pid)
        cpu0, t0 = _cpu_ticks(pids), time.monotonic()
        t_end = time.monotonic() + WINDOW_S + 1.5
        k = 0
        while time.monotonic() < t_end:
            k += 1
            http.put("/api/virtual/foot", json={"fx": 6.0 if k % 2 else -6.0})
            time.sleep(0.8)
            http.put("/api/virtual/foot", json={"fx": 0.0})
            time.sleep(0.2)
        cpu1, t1 = _cpu_ticks(pids), time.monotonic()
        fig = http.get("/api/teleop/state").json()["figures"]
        snap = http.get("/api/teleop/state").json()["snapshot"]
        snap_arm = snap.get("arm", {})
        row_watchdog = snap.get("watchdog", {}).get("stops")
        results = [q.get(timeout=60) for _ in procs]
        for p in procs:
            p.join(10)
        stop_view.set()
        if loaded:
            viewer.join(5)
        rep = None
        if peer is not None:
            out, _ = peer.communicate(timeout=120)
            rep = json.loads(out.strip().splitlines()[-1])
    row = dict(fig["last_10s"])
    span = fig["last_10s"].get("span_s") or WINDOW_S
    row["frames_per_s"] = fig["last_10s"].get("frames_received", 0) / span
    cpu: dict[str, float] = {}
    for pid, name in pids.items():
        if pid in cpu0 and pid in cpu1:
            cpu[name] = cpu.get(name, 0.0) + 100.0 * (cpu1[pid] - cpu0[pid]) / CLK_TCK / (t1 - t0)
    row["cpu"] = cpu
    row["watchdog_stops_total"] = row_watchdog
    if rep is not None:
        answered = {a[0] for a in rep["answers"]}
        row["robot_sent"] = len(rep["sent"])
        row["robot_unanswered"] = sum(1 for s in rep["sent"] if s not in answered)
        row["egm"] = {k: snap_arm.get(k) for k in ("received", "answered", "skipped", "lost")}
    add_clients(row, view_rate, results)
    return row


def main() -> None:
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rest = at_rest()
    print("default station at rest, CPU per process (% of one core): "
          + ", ".join(f"{k} {v:.1f}%" for k, v in sorted(rest.items(), key=lambda kv: -kv[1]))
          + f"; all together {sum(rest.values()):.1f}%", flush=True)
    rows = {}
    for arm in ("sim", "virtual", "egm"):
        for loaded in (False, True):
            label = {"sim": "1 kHz", "virtual": "virtual arm", "egm": "arm-clocked"}[arm]
            name = f"{label} {'loaded' if loaded else 'bare'}"
            rows[name] = measure(arm=arm, loaded=loaded)
            print(f"{name}: {json.dumps(rows[name], default=float)}", flush=True)
    print(f"\n{'condition':19s} {'ticks/s':>8s} {'missed':>7s} {'tick p50':>9s} {'tick p99':>9s} {'unanswered':>11s} "
          f"{'frames/s':>9s} {'ws/s st':>8s} {'GET p50':>8s} {'sleeper missed':>15s} {'station CPU':>12s}")
    for name, f in rows.items():
        def v(key: str, fmt: str, scale: float = 1.0, f: dict = f) -> str:
            x = f.get(key)
            return "-" if x is None else format(x * scale, fmt)
        unans = "-" if "robot_sent" not in f else f"{f['robot_unanswered']}/{f['robot_sent']}"
        print(f"{name:19s} {v('ticks_per_s', '8.0f')} {v('missed_fraction', '6.2f', 100)}% {v('tick_us_p50', '7.0f')}us "
              f"{v('tick_us_p99', '7.0f')}us {unans:>11s} {v('frames_per_s', '9.0f')} {v('ws_state_per_client', '8.1f')} "
              f"{v('get_ms_p50', '6.1f')}ms {v('sleeper_missed_fraction', '14.2f', 100)}% {sum(f['cpu'].values()):10.0f}%")
    print("\nCPU per process over the window (% of one core):")
    for name, f in rows.items():
        print(f"  {name}: " + ", ".join(f"{k} {v:.0f}%" for k, v in sorted(f["cpu"].items(), key=lambda kv: -kv[1])))
    print("(the arm-clocked rows exclude the robot side, which on a real bench is the IRC5; the virtual arm's "
          "rows include the virtual controller)")


if __name__ == "__main__":
    main()
