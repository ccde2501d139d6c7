"""The station: the one place that wires I/O together.

It owns the device links (and, with `virtual` ports, the virtual device processes), the calibration and
tare, and later the control loop and the recorder. Routes and the viewer only read its snapshots.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.settings import Settings
from hardware import protocol
from hardware.link import SerialLink
from hardware.pedal.calibration import Calibration, Tare
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.virtual.launcher import VirtualProcess

log = logging.getLogger(__name__)

REST_TARE_SAMPLES = 200  # automatic tare from the first samples after connect (foot off the pedal)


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

    def __init__(self, settings: Settings, *, geometry: PedalGeometry = DEFAULT_GEOMETRY) -> None:
        self.settings = settings
        self.geometry = geometry
        self.calibration = (Calibration.load(settings.calibration_file) if settings.calibration_file
                            else Calibration.default())
        self.tare: Tare | None = None
        self._tare_source = "none"
        self._tare_buf: list[tuple[int, ...]] = []
        self._tare_lock = threading.Lock()
        self.run_dir = Path(settings.data_dir) / "run"
        self.virtual: dict[str, VirtualProcess] = {}
        self.pedal: SerialLink | None = None
        self.buttons: SerialLink | None = None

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
            self.pedal.add_listener(self._collect_tare)
            self.pedal.start()
        if buttons_url:
            self.buttons = SerialLink(buttons_url, kind=protocol.KIND_BUTTONS, baudrate=s.baudrate,
                                      desired_rate_hz=s.buttons_rate_hz, name="buttons")
            self.buttons.start()

    def _device_url(self, kind: str, port: str, rate: int) -> str | None:
        if port == "none":
            return None
        if port != "virtual":
            return port
        vp = VirtualProcess(kind, rate_hz=rate, run_dir=self.run_dir,  # type: ignore[arg-type]
                            calibration_file=self.settings.calibration_file)
        vp.start()
        self.virtual[kind] = vp
        return vp.url

    def stop(self) -> None:
        for link in (self.pedal, self.buttons):
            if link is not None:
                link.stop()
        for vp in self.virtual.values():
            vp.stop()
        self.virtual.clear()

    # --- tare ------------------------------------------------------------------------------------
    def _collect_tare(self, tm) -> None:
        if self.tare is not None and self._tare_source != "pending":
            return
        with self._tare_lock:
            self._tare_buf.append(tm.msg.adc)
            if len(self._tare_buf) >= REST_TARE_SAMPLES:
                self.tare = Tare.from_counts(np.asarray(self._tare_buf), self.calibration)
                self._tare_source = "auto" if self._tare_source == "none" else "requested"
                self._tare_buf = []
                log.info("pedal tared from %d rest samples", REST_TARE_SAMPLES)

    def request_tare(self) -> None:
        """Take a new tare from the next samples; the foot must be off the pedal."""
        with self._tare_lock:
            self._tare_buf = []
            self._tare_source = "pending"

    # --- readings --------------------------------------------------------------------------------
    def pedal_reading(self) -> PedalReading | None:
        link = self.pedal
        if link is None or link.latest is None:
            return None
        tm = link.latest
        counts = np.asarray(tm.msg.adc, float)
        newtons = self.calibration.to_newtons(counts)
        tared = self.tare.tared(counts) if self.tare is not None else newtons - self.geometry_preloads()
        return convert_reading(tm.msg.seq, tm.t_ns, counts, newtons, tared, self.geometry,
                               tared_from=self._tare_source)

    def geometry_preloads(self) -> np.ndarray:
        return self.geometry.rest_forces_n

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
    weights = known.astype(float) if known.sum() >= 4 else np.ones(6)
    pose = np.asarray(forward_kinematics(lengths, geom, weights=weights), float)
    solid = tuple(bool(x) for x in f[:6] >= geom.solid_force_n - 1e-9)
    torque = (f[6] - f[7]) * geom.pitch_lever_mm / 1000.0  # N·m: Fz times the lever arm
    at_stop = abs(torque) >= geom.pitch_torque_at_stop_nm
    stop_t = geom.pitch_torque_at_stop_nm
    pitch = max(-stop_t, min(stop_t, torque)) / geom.pitch_stiffness_nm_per_rad
    mode = "isometric" if any(solid) or at_stop else "elastic"
    return PedalState(pose=pose, pitch=float(pitch), mode=mode, solid=solid, pitch_at_stop=bool(at_stop))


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
