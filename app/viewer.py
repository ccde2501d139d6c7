"""The 3D view: mirrors the control loop's snapshots into the viser scene at 30 Hz (`STATION_VIEW_HZ`).

viser's writes hold the GIL for a few milliseconds when much changes (and its server threads more), so
the scene lives in a process of its own: a thread here turns the loop's snapshots into small
`VizSnapshot`s at `rate_hz` (SPEC §8: 30, the subject's screen; the page draws on a change, so no faster)
and hands them over a queue; the control tick never shares a GIL with viser.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from app.viz.scene import PedalMode, SceneSetup, SceneView, VizSnapshot, board_viz, wire_viz
from hardware import lifeline

if TYPE_CHECKING:
    from app.loop import ControlLoop

log = logging.getLogger(__name__)


def _viewer_process(setup: SceneSetup, host: str, port: int, inbox: Any) -> None:
    """The view process: a SceneView fed from `inbox`; only the newest snapshot is drawn."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    lifeline.watch_parent()  # the station's death ends the view, however the station dies
    view = SceneView(setup, host=host, port=port)
    view.start()
    try:
        while True:
            try:
                msg = inbox.get(timeout=2.0)
            except queue.Empty:
                continue
            latest = None
            while True:
                if msg[0] == "stop":
                    return
                if msg[0] == "boards":
                    view.set_boards(board=msg[1], wire=msg[2])
                elif msg[0] == "snap":
                    latest = msg[1]
                try:
                    msg = inbox.get_nowait()
                except queue.Empty:
                    break
            if latest is not None:
                view.update(latest)
    finally:
        view.stop()


class _ViewProxy:
    """The parent's handle on the view process: the same two calls as SceneView."""

    def __init__(self, setup: SceneSetup, host: str, port: int) -> None:
        ctx = mp.get_context("spawn")
        self.host, self.port = host, port
        self._q = ctx.Queue(maxsize=64)
        self._proc = ctx.Process(target=_viewer_process, args=(setup, host, port, self._q), name="viewer",
                                 daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> None:
        self._proc.start()

    def _put(self, msg: tuple) -> None:
        try:
            self._q.put_nowait(msg)
        except queue.Full:
            pass  # the view is behind: drop this frame, the next one supersedes it

    def set_boards(self, *, board: Any, wire: Any) -> None:
        self._q.put(("boards", board, wire), timeout=1.0)

    def update(self, snap: VizSnapshot) -> None:
        self._put(("snap", snap))

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def stop(self) -> None:
        try:
            self._q.put(("stop",), timeout=1.0)
        except queue.Full:
            pass
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2)
        # the view is gone: frames still buffered for it have no reader, and waiting to flush them into a
        # full pipe would hang this process's exit (multiprocessing joins the queue's feeder thread)
        self._q.cancel_join_thread()
        self._q.close()


ViewProcess = _ViewProxy
"""A SceneView in a spawned process of its own (the trial replay opens a second one, app/replay.py)."""


class Viewer:
    """Owns the view process and the thread that feeds it.

    It is given what it shows, not the station: the loop's snapshots and boards (`loop`), the pedal's
    converted reading (`pedal_reading`, None without a pedal) and the forces to draw at rest."""

    def __init__(self, *, loop: ControlLoop, pedal_reading: Callable[[], Any], rest_forces_n: Any,
                 base_yaw_rad: float, host: str, port: int, rate_hz: float = 30.0,
                 in_process: bool = False) -> None:
        self.loop = loop
        self.pedal_reading = pedal_reading
        self.rest_forces_n = tuple(float(f) for f in rest_forces_n)
        self.rate_hz = rate_hz
        setup = SceneSetup(robot_base_yaw_rad=base_yaw_rad)
        self.view: Any = (SceneView(setup, host=host, port=port) if in_process
                          else _ViewProxy(setup, host, port))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._boards_key: tuple | None = None
        self.frames = 0

    @property
    def url(self) -> str:
        return self.view.url

    def start(self) -> Viewer:
        self.view.start()
        self._sync_boards({"task": "peg", "arrangement": 0})
        self._thread = threading.Thread(target=self._run, name="viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3)
        self.view.stop()

    def _sync_boards(self, run: dict | None) -> None:
        if not run:
            return
        key = (run.get("task"), run.get("arrangement"), run.get("wire_path"))
        if key == self._boards_key:
            return
        tele = self.loop
        if run.get("task") == "wire":
            name = run.get("wire_path") or next(iter(tele.wire_boards))
            self.view.set_boards(board=None, wire=wire_viz(tele.wire_boards[name]))
        else:
            self.view.set_boards(board=board_viz(tele.peg_spec.board(int(run.get("arrangement") or 0))),
                                 wire=None)
        self._boards_key = key  # only once the view has it: a full queue retries on the next frame

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += period
            try:
                self._update()
                self.frames += 1
            except Exception:
                log.exception("3D view update failed")
            delay = nxt - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                nxt = time.monotonic()

    def _update(self) -> None:
        snap = self.loop.snapshot()
        if not snap:
            return
        run = snap.get("run")
        self._sync_boards(run)
        reading = self.pedal_reading()
        pose = (0.0, 0.0, 0.0, 0.0)
        mode: PedalMode = "elastic"
        forces = self.rest_forces_n
        if reading is not None:
            p = reading.pose
            pose = (p["x_mm"], p["y_mm"], float(np.radians(p["yaw_deg"])), float(np.radians(p["pitch_deg"])))
            mode, forces = reading.mode, tuple(reading.newtons)
        leds: tuple = ()
        if run and run.get("task") == "peg":
            leds = tuple(v == "on" for v in run.get("leds", ()))
        self.view.update(VizSnapshot(
            t_ns=snap["t_ns"], joints_rad=tuple(snap["q_rad"]), pedal_pose=pose, pedal_mode=mode,
            forces8_n=forces, leds=leds, ring_touching=bool(run and run.get("alarm")),
            collisions=int(run.get("collisions", 0)) if run else 0,
            wrong_hits=int(run.get("wrong_hits", 0)) if run else 0,
            clock_s=float(run.get("clock_s", 0.0)) if run else 0.0,
            stopped=bool(snap["safety"]["stopped"]),
        ))
