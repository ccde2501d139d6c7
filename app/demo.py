"""The virtual operator: one whole peg or wire trial, headless, through the station's full input path.

Why: the tasks are only done when a trial runs end to end exactly as a subject's would - a device process
behind a real pty, the serial link, the mapping (statics for the pedal), the rate law, the safety gate,
the arm (by default the virtual controller over EGM, `--arm virtual`; `--arm sim` is pybullet's arm inside
the loop), its board's frames or the simulation's contact events, and the A3 scoring - and that needs someone to drive it. This module
is that someone: an automatic operator steering the virtual foot (a wrench pushed into the virtual pedal)
or holding buttons on the virtual button box, closed-loop on the tool position the control loop
publishes, the way a subject watches the robot.

`python -m app demo {peg,wire} --interface {pedal,buttons}` runs it and prints the trial result as
JSON on stdout. Exit codes: 0 the trial completed (even when it failed per A3 scoring, e.g. a wrong hit),
1 it did not complete (wall-clock timeout, interrupted, a device or loop failure), 2 bad arguments.

The operator, per interface:

- pedal: a desired tool velocity (P control on the position error, saturated) is turned into the foot
  wrench that produces it through the rate law (signal = v / gain, plus the zero band edge in the
  direction of v), and that wrench is pushed into the virtual pedal. Statics maps the cells back to
  ≈ the same (Fx, Fy, Fz, M); the loop closes the small remaining error. The pitch torque that makes Fz
  is Fz times the pitch lever (SPEC §3: toe up -> Fz > 0 -> +z).
- buttons: each axis's desired velocity, as a fraction of the level speed, is sigma-delta modulated into
  button presses over the operator's ticks: far from the target a button is held, near it the presses
  thin out, so on average the tool moves at the wanted speed and direction (a person taps the buttons).
  The speed level is the station's default (``TeleopConfig.button_level``) unless ``--level`` is given.

Peg: buttons in nearest-neighbour order from the tool's start; for each one rise to a safe height above
every cap near the leg, travel over the button centre, descend onto it (aim 1.5 mm into its 2 mm travel: the press
needs 0.5 mm for 30 ms) until its LED changes, then the next. Lateral motion happens only above those
caps, so the pin never meets a peg side or the board. Wire: follow the wire's centreline from plate a with a
feed-forward along its tangent (20 mm/s) plus a pull onto the nearest centreline point, holding the
wire's plane and the tool yaw, and run on past the end into plate b.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from app.control.buttons import BACKWARD, DOWN, FORWARD, LEFT, RIGHT, UP, ButtonLawConfig
from app.control.egm_arm import EgmArmConfig
from app.control.ratelaw import ForceRateConfig
from app.sim.boards import PegBoard, WireBoard, load_peg_board, load_tools, load_wire_boards
from app.sim.controller_process import VirtualControllerProcess, free_udp_port
from app.teleop import RunResult, RunSpec, Teleop, TeleopConfig
from hardware import protocol
from hardware.link import SerialLink
from hardware.pedal.calibration import Calibration
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.pedal.tare import TareCollector
from hardware.virtual.launcher import VirtualProcess

log = logging.getLogger(__name__)

Task = Literal["peg", "wire"]
Interface = Literal["pedal", "buttons"]

EXIT_COMPLETED = 0
EXIT_NOT_COMPLETED = 1
EXIT_BAD_ARGS = 2

DEFAULT_RATE_HZ: dict[str, int] = {"pedal": 1000, "buttons": 200}  # SPEC §5 device frame rates


@dataclass(frozen=True)
class OperatorConfig:
    """How the virtual operator drives; each default says why."""

    rate_hz: float = 50.0
    """Operator updates per second: a person's visuomotor loop is slower; the station publishes at 100 Hz."""
    position_gain_per_s: float = 6.0
    """Desired speed per mm of error (1/s): settles in ~0.2 s; with the ~20-40 ms input-to-arm delay the
    loop gain x delay stays below 0.25, far from oscillation."""
    max_speed_mm_s: float = 45.0
    """Travel speed cap, below the rate law's 50 mm/s saturation so the law stays proportional."""
    yaw_gain_per_s: float = 2.0
    """Pedal only: torque back to yaw 0 (the ring's axis must stay along the wire; the pin does not care)."""
    peg_clearance_mm: float = 8.0
    """Lateral moves only this far above every button top near the leg: the pin cannot reach a peg side."""
    peg_corridor_mm: float = 6.0
    """A peg counts as near a leg when its side comes within this of the pin's side along the straight
    line between the buttons (peg radius + pin radius + this, from the peg's axis)."""
    peg_travel_extra_mm: float = 4.0
    """Travel height above that clearance, so P control hovering around it never dips below."""
    peg_press_depth_mm: float = 1.5
    """Aim this far into the 2 mm button travel: past the 0.5 mm press depth, short of bottoming out."""
    peg_press_speed_mm_s: float = 20.0
    """Speed through the button top: a push, and the cap bottoms out at 2 mm (no wrong hit)."""
    peg_stuck_s: float = 0.25
    """Within 0.1 mm of a cap top this long without going in (a push takes ~0.1 s through it): back off
    and push again."""
    peg_back_off_mm: float = 2.0
    """How far above the top to back off before pushing again."""
    peg_align_mm: float = 1.0
    """Start descending once the tip is this close to the button axis (12 mm cap: ±6 mm)."""
    peg_realign_mm: float = 3.0
    """Give up a descent (rise again) only beyond this: tip plus pin radius stays inside the cap."""
    wire_speed_mm_s: float = 20.0
    """Along the wire: slow enough to keep the 14 mm ring centred on the 2.5 mm wire (5.75 mm of play
    all round); measured: no collisions at 20 or 25 mm/s with either interface, 20 leaves the buttons'
    25 mm/s level room for corrections."""
    wire_gain_per_s: float = 6.0
    """Pull onto the nearest centreline point (1/s): a 1 mm offset is corrected at 6 mm/s."""
    wire_overrun_mm: float = 10.0
    """The centreline is extended this far past its end, straight into plate b (the plate blocks it)."""
    wire_max_speed_mm_s: float = 25.0
    """Cap of the combined feed-forward and correction."""


# ------------------------------------------------------------------------------------------- hands


class Hand(Protocol):
    """Turns a desired tool velocity (vx, vy, vz mm/s, ωz rad/s) into device input."""

    def drive(self, v: np.ndarray) -> None: ...

    def neutral(self) -> None: ...


def wrench_for_velocity(v: np.ndarray, *, law: ForceRateConfig | None = None,
                        geom: PedalGeometry = DEFAULT_GEOMETRY, tiny: tuple[float, ...] = (0.2, 0.2, 0.2, 0.005)
                        ) -> np.ndarray:
    """The foot wrench [fx N, fy N, m N·m, pitch N·m] whose statics signal the force-rate law maps to ``v``.

    Inverse of the law outside its zero region (deadband "shift": speed = gain × distance past the band
    edge): signal = v / gain + the edge on v's side; an axis with |v| below ``tiny`` stays at rest (0).
    Fz comes from the pitch torque over the pitch lever (SPEC §3, toe up -> +z).
    """
    cfg = law or ForceRateConfig()
    va = np.asarray(v, float)
    gain, lo, hi = np.asarray(cfg.gain), np.asarray(cfg.zero.low), np.asarray(cfg.zero.high)
    vsat = np.clip(va, -np.asarray(cfg.max_speed), np.asarray(cfg.max_speed))
    edge = np.where(vsat > 0, hi, lo)
    sig = np.where(np.abs(vsat) < np.asarray(tiny), 0.0, vsat / gain + edge)
    fx, fy, fz, m = sig
    return np.array([fx, fy, m, fz * geom.pitch_lever_mm / 1000.0])


class PedalHand:
    """The virtual foot: desired velocity -> wrench -> the virtual pedal's control socket."""

    def __init__(self, device: VirtualProcess, *, law: ForceRateConfig | None = None) -> None:
        self.device = device
        self.law = law or ForceRateConfig()

    def drive(self, v: np.ndarray) -> None:
        w = wrench_for_velocity(v, law=self.law)
        self.device.command(wrench=[round(float(x), 5) for x in w])

    def neutral(self) -> None:
        self.device.command(wrench=[0.0, 0.0, 0.0, 0.0])


# (x, y, z) axis -> (bit for +, bit for -), SPEC §5 mask bits and SPEC §3 axes
_AXIS_BITS: tuple[tuple[int, int], ...] = ((RIGHT, LEFT), (FORWARD, BACKWARD), (UP, DOWN))


def sigma_delta_mask(v: np.ndarray, speed_mm_s: float, acc: np.ndarray) -> int:
    """One operator tick of button presses for velocity ``v`` at the level speed; updates ``acc`` in place.

    Each axis accumulates the wanted fraction of the level speed and presses when half a tick's worth is
    owed, so presses average to the wanted speed (held continuously when it saturates).
    """
    mask = 0
    for i, (plus, minus) in enumerate(_AXIS_BITS):
        acc[i] += float(np.clip(v[i] / speed_mm_s, -1.0, 1.0))
        if acc[i] >= 0.5:
            mask |= plus
            acc[i] -= 1.0
        elif acc[i] <= -0.5:
            mask |= minus
            acc[i] += 1.0
    return mask


class ButtonHand:
    """The virtual button box: desired velocity -> held buttons (sigma-delta per axis)."""

    def __init__(self, device: VirtualProcess, *, speed_mm_s: float) -> None:
        self.device = device
        self.speed_mm_s = speed_mm_s
        self._acc = np.zeros(3)
        self._mask: int | None = None

    def drive(self, v: np.ndarray) -> None:
        self._send(sigma_delta_mask(v, self.speed_mm_s, self._acc))

    def neutral(self) -> None:
        self._acc[:] = 0.0
        self._send(0)

    def _send(self, mask: int) -> None:
        if mask != self._mask:  # the box repeats its state at 200 Hz; only changes need a command
            self.device.command(mask=mask)
            self._mask = mask


# --------------------------------------------------------------------------------------- operators


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p to the segment a-b (2D or 3D)."""
    d = b - a
    n2 = float(d @ d)
    t = 0.0 if n2 == 0 else min(1.0, max(0.0, float((p - a) @ d) / n2))
    return float(np.linalg.norm(p - (a + t * d)))


def _p_velocity(err: np.ndarray, gain: float, vmax: float) -> np.ndarray:
    v = gain * np.asarray(err, float)
    n = float(np.linalg.norm(v))
    return v * (vmax / n) if n > vmax else v


@dataclass
class PegOperator:
    """Presses every button from above. ``step`` is pure: snapshot values in, desired velocity out."""

    board: PegBoard
    start_tcp_mm: np.ndarray
    config: OperatorConfig = field(default_factory=OperatorConfig)
    order: list[int] = field(init=False)
    _i: int = field(init=False, default=0)
    _descending: bool = field(init=False, default=False)
    _backing_off: bool = field(init=False, default=False)
    _stuck_since: float | None = field(init=False, default=None)
    retries: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        start = np.asarray(self.start_tcp_mm, float)
        self.order = self._nearest_order(start)
        pin_r = load_tools().pin.diameter_mm / 2
        reach = self.board.spec.peg_diameter_mm / 2 + pin_r + self.config.peg_corridor_mm
        # The height lateral motion needs on each leg: above every cap whose peg is near the straight
        # line from the previous button (or the start) to this one, both ends included.
        self.z_clear: list[float] = []
        prev = start[:2]
        for i in self.order:
            here = np.array([self.board.pegs[i].x_mm, self.board.pegs[i].y_mm])
            tops = [pg.button_top_z_mm for pg in self.board.pegs
                    if _segment_distance(np.array([pg.x_mm, pg.y_mm]), prev, here) <= reach]
            self.z_clear.append(max(tops) + self.config.peg_clearance_mm)
            prev = here

    def _nearest_order(self, start: np.ndarray) -> list[int]:
        left = [pg.peg_id for pg in self.board.pegs]
        pos, out = start[:2], []
        while left:
            nxt = min(left, key=lambda i: math.dist(pos, (self.board.pegs[i].x_mm, self.board.pegs[i].y_mm)))
            out.append(nxt)
            left.remove(nxt)
            pos = np.array([self.board.pegs[nxt].x_mm, self.board.pegs[nxt].y_mm])
        return out

    @property
    def finished(self) -> bool:
        return self._i >= len(self.order)

    def step(self, tcp_mm: np.ndarray, done: list[bool], *, now_s: float = 0.0) -> np.ndarray:
        """Desired (vx, vy, vz) for the tip at ``tcp_mm``; ``done`` per button (its LED changed)."""
        cfg = self.config
        while not self.finished and done[self.order[self._i]]:
            self._i += 1
            self._descending = self._backing_off = False
            self._stuck_since = None
        tcp = np.asarray(tcp_mm, float)
        if self.finished:  # lift off the last button and wait for the result
            z_off = self.board.pegs[self.order[-1]].button_top_z_mm + cfg.peg_clearance_mm
            return _p_velocity(np.array([0.0, 0.0, z_off - tcp[2]]), cfg.position_gain_per_s,
                               cfg.max_speed_mm_s)
        pg = self.board.pegs[self.order[self._i]]
        z_clear = self.z_clear[self._i]
        top = pg.button_top_z_mm
        exy = np.array([pg.x_mm - tcp[0], pg.y_mm - tcp[1]])
        dxy = float(np.linalg.norm(exy))
        if self._descending and dxy > cfg.peg_realign_mm:
            self._descending = False
        elif not self._descending and dxy < cfg.peg_align_mm and tcp[2] > z_clear - 1.0:
            self._descending = True
        if not self._descending:
            lateral_ok = tcp[2] >= z_clear
            err = np.array([exy[0] if lateral_ok else 0.0, exy[1] if lateral_ok else 0.0,
                            z_clear + cfg.peg_travel_extra_mm - tcp[2]])
            return _p_velocity(err, cfg.position_gain_per_s, cfg.max_speed_mm_s)
        # Held on the cap's top surface without going in (the sim used to stop the pin
        # within Bullet's 1 µm margin above the top): back off and push again. Judged by position, not
        # by the arm's "blocked" flag, which is off on every tick the operator is not pushing down.
        if top - 0.1 < tcp[2] < top + 0.1:
            if self._stuck_since is None:
                self._stuck_since = now_s
            elif now_s - self._stuck_since > cfg.peg_stuck_s:
                self._backing_off, self._stuck_since = True, None
                self.retries += 1
        else:
            self._stuck_since = None
        if self._backing_off:
            if tcp[2] >= top + cfg.peg_back_off_mm - 0.3:
                self._backing_off = False
            err = np.array([exy[0], exy[1], top + cfg.peg_back_off_mm - tcp[2]])
            return _p_velocity(err, cfg.position_gain_per_s, cfg.max_speed_mm_s)
        v = _p_velocity(np.array([exy[0], exy[1], top - cfg.peg_press_depth_mm - tcp[2]]),
                        cfg.position_gain_per_s, cfg.max_speed_mm_s)
        if tcp[2] > top - cfg.peg_press_depth_mm:  # a firm push through the top, not a creep onto it
            v[2] = min(v[2], -cfg.peg_press_speed_mm_s)
        return v


@dataclass
class WireOperator:
    """Rides the wire from plate a into plate b: tangent feed-forward plus a pull onto the centreline."""

    board: WireBoard
    config: OperatorConfig = field(default_factory=OperatorConfig)
    _k: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        pts = np.asarray(self.board.points_mm, float)
        t_end = pts[-1] - pts[-2]
        t_end /= np.linalg.norm(t_end)
        self.points = np.vstack([pts, pts[-1] + self.config.wire_overrun_mm * t_end])

    def closest(self, tcp_mm: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """(segment index, nearest centreline point, unit tangent there), searched near the last segment."""
        p = np.asarray(tcp_mm, float)
        lo, hi = max(0, self._k - 10), min(len(self.points) - 1, self._k + 30)
        a, b = self.points[lo:hi], self.points[lo + 1:hi + 1]
        d = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        q = a + t[:, None] * d
        j = int(np.argmin(np.linalg.norm(q - p, axis=1)))
        self._k = lo + j
        return self._k, q[j], d[j] / np.linalg.norm(d[j])

    def step(self, tcp_mm: np.ndarray) -> np.ndarray:
        cfg = self.config
        _, q, tangent = self.closest(tcp_mm)
        v = cfg.wire_speed_mm_s * tangent + cfg.wire_gain_per_s * (q - np.asarray(tcp_mm, float))
        n = float(np.linalg.norm(v))
        return v * (cfg.wire_max_speed_mm_s / n) if n > cfg.wire_max_speed_mm_s else v


# ------------------------------------------------------------------------------------------ runner


class DemoError(RuntimeError):
    """The demo could not run its trial (a device, the link or the control loop failed to come up)."""


@dataclass(frozen=True)
class DemoOptions:
    task: Task
    interface: Interface
    seed: int = 0
    rate_hz: int | None = None  # device frame rate; None: DEFAULT_RATE_HZ of the interface
    timeout_s: float = 240.0
    arrangement: int = 0
    wire_path: str | None = None
    level: int | None = None  # button speed level; None: the station default
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    # "sim": the real Mega firmware on the emulated board (hardware.firmware) instead of the imitation
    device: Literal["virtual", "sim"] = "virtual"
    # "sim": pybullet's arm inside the loop; "virtual": the virtual controller over EGM, scored by its board
    arm: Literal["sim", "virtual"] = "virtual"


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise DemoError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


def run_demo(opts: DemoOptions) -> tuple[int, dict[str, Any]]:
    """Run one trial; returns (exit code, the JSON-ready report)."""
    t_wall = time.monotonic()
    rate = opts.rate_hz or DEFAULT_RATE_HZ[opts.interface]
    # The reader thread, the operator and the 1 kHz control thread share the GIL: switch often enough
    # that the tick is not kept waiting for the default 5 ms (as the station does).
    sys.setswitchinterval(0.001)
    device: VirtualProcess | None = None
    link: SerialLink | None = None
    teleop: Teleop | None = None
    hand: Hand | None = None
    controller: VirtualControllerProcess | None = None
    board: SerialLink | None = None
    try:
        config = TeleopConfig()
        if opts.arm == "virtual":  # the arm and its board in their own process, as STATION_ARM=virtual
            port = free_udp_port()
            controller = VirtualControllerProcess(station_port=port)
            controller.start()
            board = SerialLink(controller.url, kind=protocol.KIND_BOARD, name="board")
            board.start()
            _wait(lambda: board is not None and board.connected, 15.0, "the virtual controller's board")
            config = TeleopConfig(arm_link=EgmArmConfig(port=port, host="127.0.0.1", controller="127.0.0.1",
                                                        scene=controller.control_path, start_speed_mm_s=200.0))
        device = VirtualProcess(opts.interface, rate_hz=rate, seed=opts.seed, firmware=opts.device == "sim").start()
        kind = protocol.KIND_PEDAL if opts.interface == "pedal" else protocol.KIND_BUTTONS
        link = SerialLink(device.url, kind=kind, desired_rate_hz=rate, name=opts.interface).start()
        _wait(lambda: link.connected and link.latest is not None, 15.0, f"the virtual {opts.interface}")
        tares = TareCollector(Calibration.default(), DEFAULT_GEOMETRY)  # as the station's automatic tare
        if opts.interface == "pedal":
            link.add_listener(tares.listener)
            try:
                tares.wait(10.0)
            except TimeoutError as exc:
                raise DemoError(str(exc)) from None
        teleop = Teleop(pedal=link if opts.interface == "pedal" else None,
                        buttons=link if opts.interface == "buttons" else None, tared=tares.tared,
                        board=board, config=config).start()
        if opts.interface == "pedal":
            hand = PedalHand(device)
        else:
            if opts.level is not None:
                teleop.set_button_level(opts.level)
            level = opts.level if opts.level is not None else teleop.config.button_level
            hand = ButtonHand(device, speed_mm_s=teleop.config.buttons.levels_mm_s[level])
        hand.neutral()
        # The safety gate starts latched: the arm moves only once neutral input has been seen.
        teleop.set_interface(opts.interface)
        _wait(lambda: bool(teleop.snapshot()) and not teleop.snapshot()["safety"]["stopped"], 10.0,
              "the safety gate to release on neutral input")
        spec = RunSpec(task=opts.task, interface=opts.interface, kind="trial", arrangement=opts.arrangement,
                       wire_path=opts.wire_path, start_plate="a")
        started = teleop.start_run(spec)
        start_tcp = np.asarray(started["tcp_mm"], float)
        log.info("%s trial started with the %s at %s", opts.task, opts.interface, start_tcp.round(1).tolist())
        stats: dict[str, int] = {}
        result, timed_out = _operate(teleop, hand, opts, start_tcp, t_wall, stats)
        hand.neutral()
        report = _report(opts, result, rate=rate, timed_out=timed_out, wall_s=time.monotonic() - t_wall,
                         level=getattr(hand, "speed_mm_s", None), retries=stats.get("press_retries", 0))
        report["figures"] = teleop.figures()
        code = EXIT_COMPLETED if result is not None and result.status == "completed" else EXIT_NOT_COMPLETED
        return code, report
    finally:
        if hand is not None and device is not None and device.alive:
            try:
                hand.neutral()
            except Exception:  # the device may be the thing that failed
                log.debug("could not release the input", exc_info=True)
        if teleop is not None:
            teleop.stop()
        if link is not None:
            link.stop()
        if device is not None:
            device.stop()
        if board is not None:
            board.stop()
        if controller is not None:
            controller.stop()


def _operate(teleop: Teleop, hand: Hand, opts: DemoOptions, start_tcp: np.ndarray, t_wall: float,
             stats: dict[str, int]) -> tuple[RunResult | None, bool]:
    """The operator's loop at ``rate_hz`` until the run finishes or the wall clock runs out.

    Returns (the run's result, timed out); ``stats`` receives the operator's own counts."""
    cfg = opts.operator
    if opts.task == "peg":
        peg_op = PegOperator(load_peg_board().board(opts.arrangement), start_tcp, cfg)
        wire_op = None
    else:
        boards = load_wire_boards()
        wire_op = WireOperator(boards[opts.wire_path or next(iter(boards))], cfg)
        peg_op = None
    led_start = None
    next_log = 0.0
    period = 1.0 / cfg.rate_hz
    deadline = time.monotonic()
    while True:
        if teleop.results:
            return teleop.results[-1], False
        if time.monotonic() - t_wall > opts.timeout_s:
            log.warning("no result after %.0f s: stopping the trial", opts.timeout_s)
            hand.neutral()
            try:
                return teleop.stop_run(f"demo timed out after {opts.timeout_s:.0f} s"), True
            except Exception:
                log.exception("could not stop the run")
                return (teleop.results[-1] if teleop.results else None), True
        snap = teleop.snapshot()
        run = snap.get("run")
        if snap["safety"]["stopped"]:
            hand.neutral()  # a stop (stale input, workspace) releases only on neutral input
        elif run is not None:
            tcp = np.asarray(snap["tcp_mm"], float)
            if peg_op is not None:
                leds = list(run["leds"])
                led_start = led_start or leds
                v3 = peg_op.step(tcp, [a != b for a, b in zip(leds, led_start, strict=True)],
                                 now_s=time.monotonic())
                stats["press_retries"] = peg_op.retries
            else:
                assert wire_op is not None
                v3 = wire_op.step(tcp)
            yaw = float(snap["tool_yaw_rad"])
            wz = -cfg.yaw_gain_per_s * yaw if abs(yaw) > 0.005 else 0.0
            hand.drive(np.array([v3[0], v3[1], v3[2], wz]))
            if time.monotonic() >= next_log:
                next_log = time.monotonic() + 1.0
                log.debug("tcp %s v %s flags %s run %s", tcp.round(2).tolist(), np.round(v3, 1).tolist(),
                          snap["flags"], {k: run.get(k) for k in ("phase", "leds", "collisions", "clock_s")})
        deadline += period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            deadline = time.monotonic()  # fell behind: no burst of catch-up commands


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _report(opts: DemoOptions, res: RunResult | None, *, rate: int, timed_out: bool, wall_s: float,
            level: float | None, retries: int = 0) -> dict[str, Any]:
    status = "timed_out" if timed_out else (res.status if res is not None else "no_result")
    out: dict[str, Any] = {
        "task": opts.task, "interface": opts.interface, "status": status, "seed": opts.seed,
        "device_rate_hz": rate, "wall_time_s": round(wall_s, 3),
    }
    if opts.task == "peg":
        out["arrangement"] = opts.arrangement
    else:
        out["wire_path"] = opts.wire_path or next(iter(load_wire_boards()))
    if level is not None:
        out["button_speed_mm_s"] = level
    if res is None:
        out.update(success=False, completion_time_s=None, path_length_mm=None, result=None, figures=None)
        return out
    r = _jsonable(res.result)
    out["success"] = bool(r.get("success"))
    out["completion_time_s"] = r.get("completion_time_s")
    out["path_length_mm"] = round(res.path_length_mm, 3)
    if opts.task == "peg":
        out["press_retries"] = retries
        out["presses"] = sum(1 for p in r.get("presses", ()) if not p.get("repeat"))
        out["order"] = r.get("order")
        out["n_wrong_hits"] = r.get("n_wrong_hits", len(r.get("wrong_hits", ())))
        out["wrong_hits"] = r.get("wrong_hits")
        out["failure_reason"] = r.get("failure_reason")
    else:
        out["start_plate"] = r.get("start_plate")
        out["finish_plate"] = r.get("finish_plate")
        out["collisions"] = r.get("collisions")
        out["collision_time_s"] = r.get("collision_time_s")
        out["collision_intervals"] = [{"start_s": c["start_s"], "end_s": c["end_s"], "duration_s": c["duration_s"]}
                                      for c in r.get("intervals", ())]
    out["result"] = r
    out["figures"] = None
    return out


# --------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    d = argparse.ArgumentParser(
        prog="python -m app demo",
        description="Run one peg or wire trial through the full path (virtual device process, pty, serial "
        "link, mapping, rate law, safety, arm, scoring) with an automatic operator, and print the result "
        "as JSON. Exit 0: completed; 1: not completed (timeout); 2: bad arguments.")
    d.add_argument("task", choices=("peg", "wire"), help="A3 task")
    d.add_argument("--interface", choices=("pedal", "buttons"), required=True, help="input device")
    d.add_argument("--seed", type=int, default=0, help="seed of the virtual pedal's ADC noise (default 0)")
    d.add_argument("--rate", type=int, default=None,
                   help="device frame rate in Hz, 1..2000 (default: pedal 1000, buttons 200)")
    d.add_argument("--timeout", type=float, default=240.0, help="wall-clock limit of the whole trial, s (240)")
    d.add_argument("--arrangement", type=int, default=0, help="peg: index of the board arrangement (0)")
    d.add_argument("--path", dest="wire_path", default=None, help="wire: path name (default: the first)")
    d.add_argument("--level", type=int, default=None,
                   help="buttons: speed level index into ButtonLawConfig.levels_mm_s (default: the station's)")
    d.add_argument("--device", choices=("virtual", "sim"), default="virtual",
                   help="virtual: the Python device; sim: the Mega firmware on simavr (docs/FIRMWARE.md)")
    d.add_argument("--arm", choices=("sim", "virtual"), default="virtual",
                   help="sim: pybullet's arm inside the loop; virtual: the virtual controller over EGM, the "
                        "presses and wire contacts scored from its board's frames (docs/ARM.md)")
    d.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    return d


def parse_options(argv: list[str] | None = None) -> DemoOptions:
    """Parse and validate; bad input exits 2 with a message naming the option (argparse's contract)."""
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.rate is not None and not 1 <= a.rate <= 2000:
        parser.error(f"--rate must be between 1 and 2000 Hz, got {a.rate}")
    if not (math.isfinite(a.timeout) and a.timeout > 0):
        parser.error(f"--timeout must be a positive number of seconds, got {a.timeout}")
    if a.task == "peg":
        n = len(load_peg_board().arrangements)
        if not 0 <= a.arrangement < n:
            parser.error(f"--arrangement must be 0..{n - 1}, got {a.arrangement}")
    if a.wire_path is not None:
        if a.task != "wire":
            parser.error("--path applies to the wire task only")
        names = list(load_wire_boards())
        if a.wire_path not in names:
            parser.error(f"--path {a.wire_path!r} is not a wire path; one of {', '.join(names)}")
    if a.level is not None:
        if a.interface != "buttons":
            parser.error("--level applies to the buttons interface only")
        n = len(ButtonLawConfig().levels_mm_s)
        if not 0 <= a.level < n:
            parser.error(f"--level must be 0..{n - 1}, got {a.level}")
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    return DemoOptions(task=a.task, interface=a.interface, seed=a.seed, rate_hz=a.rate, timeout_s=a.timeout,
                       arrangement=a.arrangement, wire_path=a.wire_path, level=a.level, device=a.device,
                       arm=a.arm)


def main(argv: list[str] | None = None) -> int:
    opts = parse_options(argv)
    try:
        code, report = run_demo(opts)
    except Exception as exc:  # a device or the loop failed: say so, never a traceback only
        log.exception("demo failed")
        print(f"error: the demo could not run: {exc}", file=sys.stderr)
        return EXIT_NOT_COMPLETED
    print(json.dumps(report, indent=1))
    return code

