"""The station: the one place that wires I/O together.

It owns the device links (and, with `virtual` ports, the virtual device processes), the calibration and
tare, and later the control loop and the recorder. Routes and the viewer only read its snapshots.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.control.watchdog import WatchdogConfig
from app.db.recorder import Recorder, SampleRecord
from app.loop import ControlLoop
from app.settings import Settings
from app.teleop import RunResult, Teleop, TeleopConfig
from hardware import protocol
from hardware.link import SerialLink
from hardware.pedal.calibration import Calibration, Tare
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.pedal.statics import command_matrix
from hardware.pedal.tare import TareCollector
from hardware.virtual.launcher import VirtualProcess

log = logging.getLogger(__name__)


@dataclass
class PedalReading:
    """One pedal sample, converted: what `/api/pedal/latest` and `/ws/live` show."""

    seq: int
    t_ns: int
    counts: list[int]
    newtons: list[float]
    tared: list[float]
    wrench: dict[str, float]
    pose: dict[str, float]
    mode: str
    tared_from: str

    def as_dict(self) -> dict:
        return self.__dict__.copy()


class Station:
    """Devices, calibration, tare; started and stopped by the app's lifespan."""

    def __init__(self, settings: Settings, *, geometry: PedalGeometry = DEFAULT_GEOMETRY,
                 recorder: Recorder | None = None, sessionmaker: Any = None) -> None:
        self.settings = settings
        self.recorder = recorder
        self.sessionmaker = sessionmaker
        self.captures: CaptureRecorder | None = None
        self.button_captures: CaptureRecorder | None = None
        self.geometry = geometry
        self.calibration = (Calibration.load(settings.calibration_file) if settings.calibration_file
                            else Calibration.default())
        self.tares = TareCollector(self.calibration, geometry)
        self._reading_cache: tuple[Any, PedalReading] | None = None
        self.run_dir = Path(settings.data_dir) / "run"
        self.virtual: dict[str, VirtualProcess] = {}
        self.pedal: SerialLink | None = None
        self.buttons: SerialLink | None = None
        self.teleop: ControlLoop | None = None  # Teleop, or TeleopProcess: the same contract
        self.viewer = None
        self.lsl: Any = None  # app.lsl.LslPublisher with STATION_LSL=true: fed every tick of a run

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        s = self.settings
        try:
            pedal_url = self._device_url("pedal", s.pedal_port, s.pedal_rate_hz)
            buttons_url = self._device_url("buttons", s.buttons_port, s.buttons_rate_hz)
        except Exception:
            self.stop()
            raise
        if pedal_url:
            self.pedal = SerialLink(pedal_url, kind=protocol.KIND_PEDAL, baudrate=s.baudrate,
                                    desired_rate_hz=s.pedal_rate_hz, name="pedal")
            self.pedal.add_listener(self._on_pedal_frame)
            self.pedal.start()
        if buttons_url:
            self.buttons = SerialLink(buttons_url, kind=protocol.KIND_BUTTONS, baudrate=s.baudrate,
                                      desired_rate_hz=s.buttons_rate_hz, name="buttons")
            self.buttons.start()
        # the reader threads and the web server share the GIL with the control thread: switch often
        # enough that a 1 kHz tick is not kept waiting for the default 5 ms
        sys.setswitchinterval(0.001)
        config = TeleopConfig(rate_hz=s.control_rate_hz, watchdog=WatchdogConfig(
            late_after_ms=s.control_late_ms, late_run=s.control_late_run))
        if s.control_process:
            from app.control_process import TeleopProcess

            self.teleop = TeleopProcess(pedal=self.pedal, buttons=self.buttons, config=config,
                                        calibration=self.calibration, geometry=self.geometry,
                                        on_sample=self._on_sample, on_event=self._on_event,
                                        on_finish=self._on_finish)
            self.teleop.start()
            self._send_tare()
        else:
            self.teleop = Teleop(pedal=self.pedal, buttons=self.buttons, tared=self.tared, config=config,
                                 on_sample=self._on_sample, on_event=self._on_event, on_finish=self._on_finish)
            self.teleop.start()
        if self.pedal is not None and self.recorder is not None and self.sessionmaker is not None:
            self.captures = CaptureRecorder(self).start()
        if self.buttons is not None and self.recorder is not None and self.sessionmaker is not None:
            # button-round captures (A3.3, interface 2) keep the box's frames as the pedal's keep its cells
            self.button_captures = CaptureRecorder(self, interface="buttons").start()
        if s.viser_port:
            from app.viewer import Viewer

            self.viewer = Viewer(loop=self.teleop, pedal_reading=self.pedal_reading,
                                 rest_forces_n=self.geometry.rest_forces_n,
                                 base_yaw_rad=self.teleop.config.arm.base_yaw_rad, host=s.host,
                                 port=s.viser_port).start()

    def _device_url(self, kind: str, port: str, rate: int) -> str | None:
        if port == "none":
            return None
        if port not in ("virtual", "sim"):
            return port
        vp = VirtualProcess(kind, rate_hz=rate, run_dir=self.run_dir,  # type: ignore[arg-type]
                            calibration_file=self.settings.calibration_file, firmware=port == "sim")
        vp.start()
        self.virtual[kind] = vp
        return vp.url

    def stop(self) -> None:
        if self.viewer is not None:
            self.viewer.stop()
            self.viewer = None
        if self.teleop is not None:
            self.teleop.stop()
        for follower in (self.captures, self.button_captures):
            if follower is not None:
                follower.stop()
        self.captures = self.button_captures = None
        for link in (self.pedal, self.buttons):
            if link is not None:
                link.stop()
        for vp in self.virtual.values():
            vp.stop()
        self.virtual.clear()

    # --- tare ------------------------------------------------------------------------------------
    @property
    def tare(self) -> Tare | None:
        return self.tares.tare

    def _on_pedal_frame(self, tm: Any) -> None:
        if self.tares.add(tm.msg.adc) is not None and self.teleop is not None:
            self._send_tare()
            self.teleop.hold("pedal tared")

    def _send_tare(self) -> None:
        """The control process computes its own tared newtons: give it the rest reading in use."""
        if self.teleop is not None:
            self.teleop.set_tare(self.tares.tare)

    def request_tare(self) -> None:
        """Take a new tare from the next samples; the foot must be off the pedal (not during a run)."""
        if self.teleop is not None and (self.teleop.snapshot() or {}).get("run"):
            raise RuntimeError("a run is in progress: tare before or after it, with the foot off the pedal")
        self.tares.request()

    def tared(self, counts: Any) -> np.ndarray:
        """Tared newtons of samples (..., 8) (preloads subtracted until the first tare is taken)."""
        return self.tares.tared(counts)

    # --- recording hooks (called on the control thread: enqueue only) ---------------------------
    def _on_sample(self, row: dict) -> None:
        if self.lsl is not None:
            self.lsl.tick(row)
        if self.recorder is None or row.get("trial_id") is None:
            return
        self.recorder.record_sample(SampleRecord(
            t_ns=row["t_ns"], seq=row["seq"] if row["seq"] is not None else -1, buttons=row.get("buttons"),
            counts=row["counts"], newtons=row["tared"], signal=row["signal"], command=row["cmd"],
            pose=(*row["tcp_mm"], row["yaw_rad"]), joints=row["q_rad"], trial_id=row["trial_id"]))

    def _on_event(self, kind: str, event: dict) -> None:
        log.info("control event %s: %s", kind, {k: v for k, v in event.items() if k != "kind"})
        if self.recorder is None or kind in ("run_started", "run_finished"):
            return  # runs are recorded as trials; their start and end are the trial's own fields
        payload = {k: v for k, v in event.items() if k not in ("kind", "t_ns", "trial_id", "task_clock_s")}
        self.recorder.record_event(type=kind, source="station", t_ns=event["t_ns"],
                                   trial_id=event.get("trial_id"), payload=_jsonable(payload),
                                   task_clock_s=event.get("task_clock_s"))

    def _on_finish(self, result: RunResult) -> None:
        log.info("run finished: %s %s %s", result.spec.task, result.spec.interface, result.status)
        trial_id = result.spec.trial_id  # None when detached: the route that stopped it writes the result
        if self.recorder is None or trial_id is None:
            return
        self.recorder.submit(lambda session: record_run_result(session, trial_id, result))

    # --- readings --------------------------------------------------------------------------------
    def pedal_reading(self) -> PedalReading | None:
        link = self.pedal
        if link is None or link.latest is None:
            return None
        tm = link.latest
        cached = self._reading_cache
        if cached is not None and cached[0] is tm:
            return cached[1]  # the viewer and every /ws/live client share one conversion per frame
        counts = np.asarray(tm.msg.adc, float)
        reading = convert_reading(tm.msg.seq, tm.t_ns, counts, self.calibration.to_newtons(counts),
                                  self.tared(counts), self.geometry, tared_from=self.tares.source)
        self._reading_cache = (tm, reading)
        return reading

    def health(self) -> dict:
        links = {}
        for name, link in (("pedal", self.pedal), ("buttons", self.buttons)):
            links[name] = link.status().as_dict() if link is not None else None
        out = {"status": "ok", "time_ns": time.monotonic_ns(), "links": links,
               "virtual": {k: v.alive for k, v in self.virtual.items()}}
        out["link"] = links["pedal"]
        return out


@dataclass(frozen=True)
class PedalState:
    """Where the pedal is, as the cells tell it: pose from forward kinematics, pitch, mode."""

    pose: np.ndarray  # x mm, y mm, yaw rad
    pitch: float  # rad, toe up +
    mode: str  # "elastic" | "isometric"
    solid: tuple[bool, ...]  # guides at solid length
    pitch_at_stop: bool


def pedal_state_from_tared(tared: np.ndarray, geom: PedalGeometry) -> PedalState:
    """Pose and mode from tared cell forces: lengths by Hooke's law, pose by forward kinematics.

    Isometric means some guide reads at least its solid force or the pitch torque reaches the stop:
    the pedal no longer moves and the cells carry the rising force (3.4, 3.7.2).
    """
    from hardware.pedal.kinematics import forward_kinematics
    from hardware.pedal.statics import implied_lengths

    f = geom.rest_forces_n + np.asarray(tared, float)
    lengths = implied_lengths(f[:6], geom)
    known = lengths < geom.slack_length_mm
    weights = known.astype(float) if known.sum() >= 3 else np.ones(6)  # as command_wrench does
    pose = np.asarray(forward_kinematics(lengths, geom, weights=weights), float)
    solid = tuple(bool(x) for x in f[:6] >= geom.solid_force_n - 1e-9)
    torque = (f[6] - f[7]) * geom.pitch_lever_mm / 1000.0  # N·m: Fz times the lever arm
    at_stop = abs(torque) >= geom.pitch_torque_at_stop_nm
    stop_t = geom.pitch_torque_at_stop_nm
    pitch = max(-stop_t, min(stop_t, torque)) / geom.pitch_stiffness_nm_per_rad
    mode = "isometric" if any(solid) or at_stop else "elastic"
    return PedalState(pose=pose, pitch=float(pitch), mode=mode, solid=solid, pitch_at_stop=bool(at_stop))


def run_measures(result: RunResult) -> Any:
    """What a finished run measured, as the records take it (wrong hits and collisions are already
    events, written as they happened; these are the counts and the whole result for run_result)."""
    from app.db.records import RunMeasures

    r = result.result
    peg = result.spec.task == "peg"
    return RunMeasures(
        status=result.status, ended_ns=result.ended_ns,
        sim_wrong_hits=int(r.get("n_wrong_hits", len(r.get("wrong_hits", ())))) if peg else None,
        collisions_count=None if peg else int(r.get("collisions", 0)),
        collisions_duration_s=None if peg else float(r.get("collision_time_s", 0.0)),
        completion_time_s=r.get("completion_time_s"),
        payload={"status": result.status, "run_kind": result.spec.kind, "path_length_mm": result.path_length_mm,
                 "started_ns": result.started_ns, "result": _jsonable(r)},
    )


def record_run_result(session: Any, trial_id: int, result: RunResult) -> None:
    """Write a run that ended by itself (scored, practice time over, stop, e-stop, error) into its trial."""
    from app.db import records
    from app.db.models import Trial

    trial = session.get(Trial, trial_id)
    if trial is None or trial.status != "running":
        log.warning("run result for trial %s ignored: the trial is %s", trial_id,
                    "missing" if trial is None else trial.status)
        return
    r = result.result
    measures = run_measures(result)
    who = str(r.get("stopped_by") or "station")
    if result.status != "completed":
        records.interrupt_trial(session, trial, reason=str(r.get("stop_reason") or result.status), who=who,
                                measures=measures)
        return
    if result.spec.kind == "practice":
        records.finish_trial(session, trial, outcome="completed", completion_time_s=None, measures=measures,
                             who="station")
        return
    records.finish_trial(session, trial, outcome="completed" if r.get("success", True) else "failed",
                         completion_time_s=None, measures=measures, who="station")


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if hasattr(v, "__dataclass_fields__"):
        return _jsonable({f: getattr(v, f) for f in v.__dataclass_fields__})
    if isinstance(v, float | int | str | bool) or v is None:
        return v
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


class CaptureRecorder:
    """Records a device at full rate into the calibration capture of its interface running in the database:
    the pedal's counts, tared newtons and statics signal, or the button box's masks (button rounds).

    The database is the truth: the experimenter starts and finishes captures through the study API, and
    this thread follows. Samples are tagged by time (the capture's monotonic start and end), so the
    poll interval loses nothing: the last second of samples is kept in a buffer until its capture is
    known. Runs on its own thread; only the recorder touches the disk.
    """

    POLL_S = 0.2
    HOLD_NS = 300_000_000  # keep samples this long before writing, so a capture's end is known first

    def __init__(self, station: Station, *, interface: Literal["pedal", "buttons"] = "pedal") -> None:
        self.station = station
        self.interface = interface
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf: deque = deque(maxlen=20_000)
        self._active: tuple[int, int] | None = None  # (capture id, started_ns)
        self._sent_ns = 0
        self.samples_recorded = 0

    @property
    def _link(self) -> SerialLink | None:
        return self.station.pedal if self.interface == "pedal" else self.station.buttons

    def start(self) -> CaptureRecorder:
        link = self._link
        assert link is not None
        self._q = link.subscribe(maxsize=50_000)
        self._thread = threading.Thread(target=self._run, name="capture-recorder", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3)
        if self._link is not None:
            self._link.unsubscribe(self._q)
        self._drain()
        if self._active is not None:  # the station stops during a capture: keep what it recorded
            try:
                self._flush(self._active[0], upto_ns=time.monotonic_ns())
            except Exception:
                log.exception("could not write the last samples of capture %s", self._active[0])

    def _drain(self) -> None:
        try:
            while True:
                self._buf.append(self._q.get_nowait())
        except queue.Empty:
            pass

    def _run(self) -> None:
        last_poll = 0.0
        while not self._stop.wait(0.05):
            self._drain()
            try:
                if time.monotonic() - last_poll >= self.POLL_S:
                    last_poll = time.monotonic()
                    self._poll()
                if self._active is not None:
                    self._flush(self._active[0], upto_ns=time.monotonic_ns() - self.HOLD_NS)
            except Exception:
                log.exception("capture recording failed; retrying")

    def _poll(self) -> None:
        from app.db.models import CalibrationCapture
        from app.db.records import running_capture

        with self.station.sessionmaker() as session:
            cap = running_capture(session)
            current = (cap.id, cap.started_ns) if cap is not None and cap.interface == self.interface else None
            if self._active is not None and current != self._active:
                done = session.get(CalibrationCapture, self._active[0])
                end = done.ended_ns if done is not None and done.ended_ns else time.monotonic_ns()
                self._flush(self._active[0], upto_ns=end)
                self._active = None
            if current is not None and self._active is None:
                self._active = current
                self._sent_ns = current[1] - 1

    def _flush(self, capture_id: int, *, upto_ns: int) -> None:
        buf = self._buf
        while buf and buf[0].t_ns <= self._sent_ns:
            buf.popleft()
        rows = []
        while buf and buf[0].t_ns <= upto_ns:
            rows.append(buf.popleft())
        if not rows:
            return
        recorder = self.station.recorder
        assert recorder is not None
        if self.interface == "buttons":
            for tm in rows:
                recorder.record_sample(SampleRecord(t_ns=tm.t_ns, seq=tm.msg.seq, buttons=(tm.msg.mask, None),
                                                    capture_id=capture_id))
            self.samples_recorded += len(rows)
            self._sent_ns = rows[-1].t_ns
            return
        counts = np.asarray([tm.msg.adc for tm in rows], float)
        tared = self.station.tared(counts)  # vectorised over rows
        # the statics command column, from the pedal's home linearisation (the fit reads the cells)
        signal = tared @ command_matrix(self.station.geometry)
        for tm, t, c in zip(rows, tared, signal, strict=True):
            recorder.record_sample(SampleRecord(t_ns=tm.t_ns, seq=tm.msg.seq, counts=tm.msg.adc, newtons=t,
                                                signal=c, capture_id=capture_id))
        self.samples_recorded += len(rows)
        self._sent_ns = rows[-1].t_ns


def convert_reading(seq: int, t_ns: int, counts: np.ndarray, newtons: np.ndarray, tared: np.ndarray,
                    geom: PedalGeometry, *, tared_from: str) -> PedalReading:
    """Counts -> newtons -> statics wrench, pose and mode (pure, for the routes and the tests)."""
    from hardware.pedal.statics import command_from_tared

    w = command_from_tared(tared, geom)
    st = pedal_state_from_tared(tared, geom)
    return PedalReading(
        seq=int(seq), t_ns=int(t_ns), counts=[int(c) for c in counts],
        newtons=[round(float(v), 4) for v in newtons], tared=[round(float(v), 4) for v in tared],
        wrench={"Fx": float(w[0]), "Fy": float(w[1]), "Fz": float(w[2]), "M": float(w[3])},
        pose={"x_mm": float(st.pose[0]), "y_mm": float(st.pose[1]),
              "yaw_deg": float(np.degrees(st.pose[2])), "pitch_deg": float(np.degrees(st.pitch))},
        mode=st.mode, tared_from=tared_from,
    )
