"""The 3D view's thread: mirrors the control loop's snapshots into the viser scene at 30 Hz.

viser's writes hold the GIL for a few milliseconds when much changes, so the view runs on its own
thread at the 30 Hz the subject's screen needs (SPEC §8), never on the control tick.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from app.viz.scene import SceneSetup, SceneView, VizSnapshot, board_viz, wire_viz

if TYPE_CHECKING:
    from app.station import Station

log = logging.getLogger(__name__)


class Viewer:
    """Owns the SceneView and its update thread."""

    def __init__(self, station: Station, *, host: str, port: int, rate_hz: float = 30.0) -> None:
        self.station = station
        self.rate_hz = rate_hz
        self.view = SceneView(SceneSetup(robot_base_yaw_rad=station.teleop.config.arm.base_yaw_rad),
                              host=host, port=port)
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
        self._boards_key = key
        tele = self.station.teleop
        if run.get("task") == "wire":
            name = run.get("wire_path") or next(iter(tele._wire_boards))
            self.view.set_boards(board=None, wire=wire_viz(tele._wire_boards[name]))
        else:
            self.view.set_boards(board=board_viz(tele._peg_spec.board(int(run.get("arrangement") or 0))),
                                 wire=None)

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
        snap = self.station.teleop.snapshot()
        if not snap:
            return
        run = snap.get("run")
        self._sync_boards(run)
        reading = self.station.pedal_reading()
        pose = (0.0, 0.0, 0.0, 0.0)
        mode = "elastic"
        forces = tuple(self.station.geometry.rest_forces_n)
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
