"""The station: the one place that wires I/O together.

It owns the device links (and, with `virtual` ports, the virtual device processes), the calibration and
tare, and later the control loop and the recorder. Routes and the viewer only read its snapshots.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np

from app.capture import CaptureRecorder
from app.control.egm_arm import EgmArmConfig
from app.control.watchdog import WatchdogConfig
from app.db.recorder import Recorder, SampleRecord, record_loop_event, sample_from_loop
from app.db.records import record_run_result
from app.db.session import disk_space
from app.loop import ControlLoop
from app.settings import Settings
from app.sim.controller_process import VirtualControllerProcess, free_udp_port
from app.teleop import RunResult, Teleop, TeleopConfig
from hardware import protocol
from hardware.link import SerialLink
from hardware.pedal.calibration import Calibration, Tare
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.pedal.reading import PedalReading, convert_reading
from hardware.pedal.tare import TareCollector
from hardware.polled import LinkMirror
from hardware.virtual.launcher import VirtualProcess

if TYPE_CHECKING:
    from app.viewer import Viewer

log = logging.getLogger(__name__)

VIRTUAL_START_SPEED_MM_S = 200.0  # the virtual arm's way to a start: nobody's hand is near it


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
        self.board: SerialLink | None = None  # the task boards' Mega (STATION_BOARD_PORT), if any
        self.teleop: ControlLoop | None = None  # Teleop, or TeleopProcess: the same contract
        # the recorded pedal trial running now: every pedal frame the link receives is kept for it, beside
        # the loop's ticks (a late loop maps only the newest frame; the record keeps them all)
        self._frames_trial: int | None = None
        self.viewer: Viewer | None = None
        self.lsl: Any = None  # app.lsl.LslPublisher with STATION_LSL=true: fed every tick of a run

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        s = self.settings
        try:
            pedal_url = self._device_url("pedal", s.pedal_port, s.pedal_rate_hz)
            buttons_url = self._device_url("buttons", s.buttons_port, s.buttons_rate_hz)
            board_url = self._device_url("board", s.board_port, protocol.BOARD_RATE_HZ)
            arm_link = self._arm_link()
            if s.arm == "virtual" and board_url is None:  # the virtual controller's own board
                board_url = self.virtual["arm"].url
        except Exception:
            self.stop()
            raise
        # with the loop in its own process that process opens the ports; this one holds mirrors it feeds
        link_cls = LinkMirror if s.control_process else SerialLink
        if pedal_url:
            self.pedal = link_cls(pedal_url, kind=protocol.KIND_PEDAL, baudrate=s.baudrate,
                                  desired_rate_hz=s.pedal_rate_hz, name="pedal")
            self.pedal.add_listener(self._on_pedal_frame)
            self.pedal.start()
        if buttons_url:
            self.buttons = link_cls(buttons_url, kind=protocol.KIND_BUTTONS, baudrate=s.baudrate,
                                    desired_rate_hz=s.buttons_rate_hz, name="buttons")
            self.buttons.start()
        if board_url:
            self.board = link_cls(board_url, kind=protocol.KIND_BOARD, baudrate=s.baudrate, desired_rate_hz=None,
                                  name="board")
            self.board.start()
        config = TeleopConfig(rate_hz=s.control_rate_hz, arm_link=arm_link, watchdog=WatchdogConfig(
            late_after_ms=s.control_late_ms, late_run=s.control_late_run))
        if s.control_process:
            from app.control_process import TeleopProcess

            pedal, buttons = self.pedal, self.buttons  # LinkMirrors here (link_cls above)
            assert pedal is None or isinstance(pedal, LinkMirror)
            assert buttons is None or isinstance(buttons, LinkMirror)
            board = self.board
            assert board is None or isinstance(board, LinkMirror)
            self.teleop = TeleopProcess(pedal=pedal, buttons=buttons, board=board,
                                        config=config,
                                        calibration=self.calibration, geometry=self.geometry,
                                        on_sample=self._on_sample, on_event=self._on_event,
                                        on_finish=self._on_finish, nice=s.control_nice)
            self.teleop.start()
            self._send_tare()
        else:
            self.teleop = Teleop(pedal=self.pedal, buttons=self.buttons, board=self.board, tared=self.tared,
                                 config=config,
                                 on_sample=self._on_sample, on_event=self._on_event, on_finish=self._on_finish)
            self.teleop.start()
        if self.recorder is not None and self.sessionmaker is not None:
            # button-round captures (A3.3, interface 2) keep the box's frames as the pedal's keep its cells
            self.captures = self._capture_recorder(self.pedal, "pedal")
            self.button_captures = self._capture_recorder(self.buttons, "buttons")
        if s.viser_port:
            from app.viewer import Viewer

            self.viewer = Viewer(loop=self.teleop, pedal_reading=self.pedal_reading,
                                 rest_forces_n=self.geometry.rest_forces_n,
                                 base_yaw_rad=self.teleop.config.arm.base_yaw_rad, host=s.viser_host,
                                 port=s.viser_port, rate_hz=s.view_hz).start()

    def _capture_recorder(self, link: SerialLink | None,
                          interface: Literal["pedal", "buttons"]) -> CaptureRecorder | None:
        if link is None or self.recorder is None:
            return None
        return CaptureRecorder(link, recorder=self.recorder, sessionmaker=self.sessionmaker, tared=self.tared,
                               geometry=self.geometry, interface=interface).start()

    def _arm_link(self) -> EgmArmConfig | None:
        """The arm the loop drives: None for pybullet's inside the loop (`sim`), else an EGM link: to the
        lab's IRC5 (`egm`) or to the virtual controller this starts (`virtual`)."""
        s = self.settings
        if s.arm == "sim":
            return None
        if s.arm == "egm":
            return EgmArmConfig(port=s.arm_port, controller=s.arm_controller, start_speed_mm_s=s.arm_start_speed_mm_s)
        port = free_udp_port()
        vc = VirtualControllerProcess(station_port=port, run_dir=self.run_dir, nice=s.control_nice)
        vc.start()
        self.virtual["arm"] = vc
        return EgmArmConfig(port=port, host="127.0.0.1", controller="127.0.0.1", scene=vc.control_path,
                            start_speed_mm_s=max(s.arm_start_speed_mm_s, VIRTUAL_START_SPEED_MM_S))

    def _device_url(self, kind: Literal["pedal", "buttons", "board"], port: str, rate: int) -> str | None:
        if port == "none":
            return None
        if port not in ("virtual", "sim"):
            return port
        vp = VirtualProcess(kind, rate_hz=rate, run_dir=self.run_dir,
                            calibration_file=self.settings.calibration_file, firmware=port == "sim",
                            nice=self.settings.control_nice)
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
        for link in (self.pedal, self.buttons, self.board):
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
        trial_id = self._frames_trial
        if trial_id is not None and self.recorder is not None:
            self.recorder.record_sample(SampleRecord(t_ns=tm.t_ns, seq=tm.msg.seq, counts=tm.msg.adc,
                                                    newtons=self.tared(tm.msg.adc), trial_id=trial_id,
                                                    kind="frame"))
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
        self.recorder.record_sample(sample_from_loop(row))

    def _on_event(self, kind: str, event: dict) -> None:
        log.info("control event %s: %s", kind, {k: v for k, v in event.items() if k != "kind"})
        # the process loop's events come in order with its frames (one pipe), the thread loop's as they happen
        if kind == "run_started":
            self._frames_trial = event.get("trial_id") if event.get("interface") == "pedal" else None
        elif kind == "run_finished":
            self._frames_trial = None
        if self.recorder is not None:
            record_loop_event(self.recorder, kind, event)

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
        msg = cast(protocol.Sample, tm.msg)  # the pedal link publishes only SAMPLE frames
        counts = np.asarray(msg.adc, float)
        reading = convert_reading(msg.seq, tm.t_ns, counts, self.calibration.to_newtons(counts),
                                  self.tared(counts), self.geometry, tared_from=self.tares.source)
        self._reading_cache = (tm, reading)
        return reading

    def health(self) -> dict:
        links = {}
        for name, link in (("pedal", self.pedal), ("buttons", self.buttons), ("board", self.board)):
            links[name] = link.status().as_dict() if link is not None else None
        out = {"status": "ok", "time_ns": time.monotonic_ns(), "links": links,
               "virtual": {k: v.alive for k, v in self.virtual.items()}}
        out["link"] = links["pedal"]
        if self.recorder is not None:  # multi-site: whether the database is reachable, what waits for it
            st = self.recorder.stats()
            out["database"] = {"lost": st.database_lost, "spooled_blocks": st.spooled, "held_writes": st.held,
                               "loss": st.loss, "kept_samples": st.kept, "samples_lost": st.samples_lost}
        reasons = []
        if self.recorder is not None and st.database_lost:
            reasons.append(f"the database takes no writes ({st.loss}): runs are stopped; {st.spooled} sample blocks "
                           f"in the spool, {st.kept} samples in memory, {st.samples_lost} lost")
        disk = out["disk"] = disk_space(self.settings.data_dir, self.settings.min_free_mb)
        if disk["below_floor"]:
            reasons.append(f"only {disk['free_mb']} MB free on {disk['path']}: new trials are refused below "
                           f"{disk['floor_mb']} MB (STATION_MIN_FREE_MB)")
        if reasons:
            out["status"], out["reasons"] = "degraded", reasons
        return out
