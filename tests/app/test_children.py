"""Children never outlive the station: a SIGKILLed station leaves no process behind; SIGTERM ends each.

The station runs as `make run` runs it (`python -m app`), with both virtual devices, the 3D view and
the control loop in a process of its own, so every kind of child is there to be orphaned.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hardware import lifeline
from hardware.virtual.launcher import VirtualProcess
from tests.app.conftest import wait_for
from tests.app.station_process import free_port, station_process

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # stations and devices as processes, signalled


def _stat(pid: int) -> tuple[int, str] | None:
    """(parent pid, state) of a process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    rest = text[text.rindex(")") + 2:].split()  # the name in parentheses may hold spaces
    return int(rest[1]), rest[0]


def alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[1] not in ("Z", "X")  # a zombie has ended; only its entry is left


def descendants(root: int) -> set[int]:
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None:
                parents[int(entry.name)] = st[0]
    found: set[int] = set()
    frontier = {root}
    while frontier:
        frontier = {pid for pid, ppid in parents.items() if ppid in frontier} - found
        found |= frontier
    return found


def cmdline(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


@pytest.fixture
def station(tmp_path):
    children: set[int] = set()
    with station_process(tmp_path, extra_env={"STATION_VISER_PORT": str(free_port()),
                                              "STATION_CONTROL_PROCESS": "true"}) as (proc, base):
        try:
            yield proc, base, children
        finally:
            for pid in children:  # only what this test started, by pid
                if alive(pid):
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)


def test_sigkilled_station_leaves_no_child(station) -> None:
    proc, _base, children = station
    # every kind of child is running: both devices, the view and the control loop (and multiprocessing's
    # resource tracker, which ends on its own when its pipe closes)
    wait_for(lambda: len([p for p in descendants(proc.pid) if "multiprocessing" in cmdline(p)]) >= 2, 30)
    children |= descendants(proc.pid)
    lines = [cmdline(p) for p in children]
    assert sum("hardware.virtual" in c for c in lines) == 2, lines
    assert sum("multiprocessing.spawn" in c for c in lines) >= 2, lines  # the view and the control loop

    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    deadline = time.monotonic() + 2.0  # the bound: no child left 2 s after the SIGKILL
    while time.monotonic() < deadline and any(alive(p) for p in children):
        time.sleep(0.05)
    left = {p: cmdline(p) for p in children if alive(p)}
    assert not left, f"children outlived the station: {left}"


def _nice(pid: int) -> set[int]:
    """The nice values of a process's threads (a nice value is a thread's on Linux)."""
    values = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(FileNotFoundError):
            text = (task / "stat").read_text()
            values.add(int(text[text.rindex(")") + 2:].split()[16]))  # field 19 of stat
    return values


def _may_raise_priority() -> bool:
    probe = "import os; os.setpriority(os.PRIO_PROCESS, 0, -10)"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def test_sigterm_ends_every_child_within_the_grace_time(station) -> None:
    """Devices, view and control process each end on SIGTERM (multiprocessing's resource tracker ignores
    SIGTERM by design and ends when its pipe closes, which the SIGKILL test covers).

    First, their priorities: the control process (every thread) and the virtual devices run at
    STATION_CONTROL_NICE (-10) where the system allows it, the station and its view at the default."""
    proc, _base, children = station
    wait_for(lambda: len([p for p in descendants(proc.pid) if "multiprocessing.spawn" in cmdline(p)]) >= 2, 30)
    ours = {p for p in descendants(proc.pid)
            if "hardware.virtual" in cmdline(p) or "multiprocessing.spawn" in cmdline(p)}
    children |= ours
    assert len(ours) == 4, {p: cmdline(p) for p in ours}
    raised = -10 if _may_raise_priority() else 0
    spawned = [_nice(p) for p in ours if "multiprocessing.spawn" in cmdline(p)]
    assert sorted(spawned, key=min) == [{raised}, {0}] if raised else spawned == [{0}, {0}], \
        f"the control process raised in every thread, the view not: {spawned}"
    devices = [p for p in descendants(proc.pid) if "hardware.virtual" in cmdline(p) or "app.sim.controller" in cmdline(p)]
    assert len(devices) == 3 and all(_nice(p) == {raised} for p in devices), "pedal, box and the virtual IRC5"
    assert _nice(proc.pid) == {0}, "the web process keeps the default priority"
    for pid in ours:
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + lifeline.GRACE_S + 1.0  # one second, and one of slack for a busy host
    while time.monotonic() < deadline and any(alive(p) for p in ours):
        time.sleep(0.02)
    assert not {p: cmdline(p) for p in ours if alive(p)}


def test_ctrl_c_at_the_terminal_stops_the_station_in_order_and_keeps_the_running_trial(tmp_path) -> None:
    """A Ctrl-C reaches the whole foreground process group: the station and every child at once. The
    children leave it to the station (they ignore SIGINT), which stops them in order: the running trial is
    ended as interrupted with its samples kept, the station exits 0, no child is left and nothing failed."""
    import httpx
    from sqlalchemy import select

    from app.db.blocks import count_samples
    from app.db.models import Trial
    from app.db.session import make_engine, make_sessionmaker
    from tests.app.station_process import auth

    with station_process(tmp_path, extra_env={"STATION_CONTROL_PROCESS": "true"}, own_group=True) as (proc, base):
        wait_for(lambda: len([p for p in descendants(proc.pid) if "multiprocessing.spawn" in cmdline(p)]) >= 1, 30)
        ours = {p for p in descendants(proc.pid)
                if "hardware.virtual" in cmdline(p) or "multiprocessing.spawn" in cmdline(p)
                or "app.sim.controller" in cmdline(p)}
        with httpx.Client(base_url=base, headers=auth(base), timeout=30) as api:
            study = api.post("/api/studies", json={"name": "ctrl-c"}).json()
            sid = api.post(f"/api/studies/{study['id']}/subjects", json={"code": "C01", "sex": "male"}).json()["id"]
            tid = api.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                                "phase": "practice"}).json()["id"]
            assert api.post(f"/api/trials/{tid}/run", json={}).status_code == 200
            ticks = api.get("/api/teleop/state").json()["snapshot"]["ticks"]
            wait_for(lambda: api.get("/api/teleop/state").json()["snapshot"]["ticks"] > ticks + 100, 30)
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        assert proc.wait(30) == 0
    log = (tmp_path / "station.log").read_text()
    for bad in ("died", "shutdown failed", "Traceback", "KeyboardInterrupt"):
        assert bad not in log, f"{bad!r} in the station's log:\n{log[-3000:]}"
    assert not {p: cmdline(p) for p in ours if alive(p)}, "a child outlived the station"
    engine = make_engine(f"sqlite:///{tmp_path / 'data' / 'station.db'}")
    try:
        with make_sessionmaker(engine)() as db:
            trial = db.scalars(select(Trial).where(Trial.id == tid)).one()
            assert trial.status == "interrupted" and trial.interrupted_reason, trial.status
            assert count_samples(db, trial_id=tid) > 0, "the trial's ticks were kept"
    finally:
        engine.dispose()


def test_sigterm_ends_a_device_whose_pty_nobody_reads(tmp_path) -> None:
    """The device's pty buffer is full and nobody reads: SIGTERM still ends it within the grace time."""
    vp = VirtualProcess("pedal", rate_hz=2000, run_dir=tmp_path / "run").start()
    try:
        fd = os.open(vp.port, os.O_RDWR | os.O_NOCTTY)  # a host that opens the port and never reads
        try:
            # at 2000 frames/s the kernel buffer is full within a second or two: frames start dropping
            wait_for(lambda: vp.command(action="status")["frames_dropped"] > 100, 20, step=0.05)
            t0 = time.monotonic()
            assert vp.proc is not None
            vp.proc.send_signal(signal.SIGTERM)
            vp.proc.wait(lifeline.GRACE_S + 2.0)
            assert time.monotonic() - t0 < lifeline.GRACE_S + 2.0
        finally:
            os.close(fd)
    finally:
        vp.stop()


def test_device_ends_when_its_lifeline_closes(tmp_path) -> None:
    """Closing the device's stdin (what the kernel does when the station dies) ends the device."""
    vp = VirtualProcess("buttons", rate_hz=200, run_dir=tmp_path / "run").start()
    try:
        assert vp.proc is not None and vp.proc.stdin is not None
        vp.proc.stdin.close()
        vp.proc.wait(lifeline.GRACE_S + 2.0)
        assert vp.proc.returncode is not None
    finally:
        vp.stop()
