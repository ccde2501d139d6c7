"""The control loop: pedal or button frame -> mapping -> rate law -> safety -> arm -> contacts -> scoring.

One thread owns the pybullet client (it creates `ArmSim` and is the only one to call it) and ticks by
absolute deadlines at `rate_hz`. Everything else talks to it through requests queued for the next tick
(start or stop a run, e-stop, reset the arm, change the mapping), and reads the snapshot it publishes.
Nothing on the tick blocks: recording goes through callbacks that only enqueue (the recorder's thread
does the I/O), and the viewer reads snapshots on its own thread.

Safety (SPEC §9) is the gate of `app.control.safety`: stale input (100 ms), lost link, e-stop or leaving
the workspace zero the command on the tick they are seen; the arm moves again only from neutral input.
"""

from __future__ import annotations

import concurrent.futures
import logging
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np

from app.control.buttons import ButtonLaw, ButtonLawConfig
from app.control.egm_arm import ArmLinkError, EgmArm, EgmArmConfig
from app.control.ratelaw import ForceRateLaw, RateLaw, ZeroRegion
from app.control.safety import SafetyConfig, SafetyEvent, SafetyGate
from app.control.watchdog import Bucket, FigureWindow, TickFigures, Watchdog, WatchdogConfig
from app.sim.boards import load_peg_board, load_wire_boards
from app.sim.events import PinOffButton, PinOnButton, RingTouchesWire
from app.sim.kinematics import ArmConfig, ArmState
from app.tasks.board_events import BoardEvents
from app.tasks.peg import PegScoring, PegScoringConfig
from app.tasks.wire import WireScoring
from hardware import protocol
from hardware.arm.egm import ROBOT_CYCLE_S
from hardware.link import TimedMessage
from hardware.pedal.fast_statics import StaticsFastPath
from hardware.pedal.geometry import DEFAULT_GEOMETRY

if TYPE_CHECKING:
    from typing import TypeAlias

    from app.sim.arm import ArmSim

    Arm: TypeAlias = ArmSim | EgmArm
    from hardware.link import FrameSource
    from hardware.pedal.calibration import Tare
    from hardware.protocol import Buttons, Sample

log = logging.getLogger(__name__)

# the simulation's contacts a task board reports itself: with a board, scoring takes the board's
SIM_TWINS_OF_BOARD_EVENTS = (PinOnButton, PinOffButton, RingTouchesWire)

Task = Literal["peg", "wire"]
Interface = Literal["pedal", "buttons"]
RunKind = Literal["practice", "trial"]


@dataclass(frozen=True)
class TeleopConfig:
    """Loop options; each default says why."""

    rate_hz: float = 1000.0  # SPEC §8: 1 kHz tick (dVRK)
    publish_every: int = 10  # snapshot at 100 Hz: enough for 30 Hz views, cheap on the tick
    latency_window: int = 20_000  # frame-arrival -> arm-target latencies kept for the figures
    button_level: int = 1  # the button box's speed level (ButtonLawConfig.levels_mm_s index)
    arm: ArmConfig = field(default_factory=ArmConfig)
    # None: the simulated arm inside this loop, ticking at rate_hz; set: the arm is an IRC5 (or anything
    # speaking EGM like one) and its messages are the loop's clock (STATION_ARM=egm, docs/ARM.md)
    arm_link: EgmArmConfig | None = None
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    buttons: ButtonLawConfig = field(default_factory=ButtonLawConfig)


@dataclass(frozen=True)
class RunSpec:
    """One practice run or trial: what the experimenter starts."""

    task: Task
    interface: Interface
    kind: RunKind = "trial"
    arrangement: int = 0  # peg: index into the board's arrangement sequence
    wire_path: str | None = None  # wire: id in experiments/boards/wire_paths.json (default: first)
    time_limit_s: float | None = 300.0  # peg: the study definition's (SPEC §7: 5 min); wire: none (A3.4.2)
    trial_id: int | None = None  # the record's id, when the study records it
    start_plate: Literal["a", "b"] = "a"
    led_start: Literal["off", "on"] = "off"  # peg: the LEDs' state at the start (study definition)
    wrong_areas: tuple[Literal["peg_side", "board"], ...] = ("peg_side",)  # peg: what a wrong hit is
    # practice: how long it lasts (the block's practice_s); the loop ends it then, with a countdown
    duration_s: float | None = None

    @property
    def finish_plate(self) -> Literal["a", "b"] | None:
        """Wire: the ring goes from its start plate to the other one."""
        if self.task != "wire":
            return None
        return "b" if self.start_plate == "a" else "a"

    @property
    def tool(self) -> Literal["pin", "ring"]:
        return "pin" if self.task == "peg" else "ring"


@dataclass
class RunResult:
    spec: RunSpec
    status: Literal["completed", "stopped", "interrupted"]
    result: dict[str, Any]
    started_ns: int
    ended_ns: int
    path_length_mm: float
    trial_id: int | None = None  # the trial the run was for, even when detached from its record


class TeleopError(RuntimeError):
    """A request the loop refused (for example a run while another is running); 409 at the API."""


SignalFn = Callable[[np.ndarray], np.ndarray]
MappingChoice = tuple[SignalFn | None, str, ZeroRegion | None]


class Teleop:
    """The control thread and its requests. Thread-safe public methods; the arm lives on the thread."""

    def __init__(
        self,
        *,
        pedal: FrameSource | None,
        buttons: FrameSource | None,
        tared: Callable[[tuple[int, ...]], np.ndarray],
        config: TeleopConfig | None = None,
        on_sample: Callable[[dict], None] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
        on_finish: Callable[[RunResult], None] | None = None,
        on_snapshot: Callable[[dict], None] | None = None,
        pre_tick: Callable[[], None] | None = None,
        on_figures: Callable[[Bucket], None] | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wait_until: Callable[[int], object] | None = None,
        wait_readable: Callable[[int, int], bool] | None = None,
        board: Any = None,
    ) -> None:
        self.config = config or TeleopConfig()
        self.pedal = pedal
        self.buttons = buttons
        self._tared = tared
        self._on_sample = on_sample
        self._on_event = on_event
        self._on_finish = on_finish
        self._on_snapshot = on_snapshot
        self._on_figures = on_figures  # each closed second of figures (the control process sends them on)
        self._pre_tick = pre_tick  # runs first in every tick, on the control thread (the control process
        # feeds its frames and requests from here, so that thread is the only one busy)
        self._arm: Arm | None = None
        self._clock = clock
        # between ticks: sleep to the next deadline, or (the control process) read the serial ports until it
        self._wait_until = wait_until or _sleep_until
        # the loop clocked by the arm: wait for its socket (fd) until a deadline, reading the serial
        # ports meanwhile (the control process) or not (a thread beside the station's link threads)
        self._wait_readable = wait_readable or _select_until
        self._publish_every = self.config.publish_every
        # the task board's link (STATION_BOARD_PORT): with one, presses and wire contacts are the board's
        # (every frame, from the link's listener: a tap shorter than a tick is two frames), not the sim's
        self.board = board
        self._board_events = BoardEvents()
        self._board_frames: deque[TimedMessage] = deque(maxlen=10_000)
        if board is not None:
            board.add_listener(self._board_frames.append)
        self._requests: deque[tuple[Callable[[Arm], Any], concurrent.futures.Future]] = deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._startup_error: BaseException | None = None
        self.gate = SafetyGate(self.config.safety)
        self._button_law = ButtonLaw(self.config.buttons, level=self.config.button_level)
        self._button_level = self.config.button_level
        self._mask: int | None = None  # the button box's latest mask (recorded per tick)
        self._measures_sent = 0  # wrong hits / collisions of the run already recorded as events
        self._rate_law: RateLaw = ForceRateLaw()
        self._signal_fn: SignalFn | None = None  # tared cells -> (Fx, Fy, Fz, M); None = statics
        self._mapping_name = "statics"
        # drive from the pedal when there is one, else the button box (no stale alarms from a device
        # the station does not have)
        self._interface: Interface = "pedal" if pedal is not None or buttons is None else "buttons"
        self._run: RunSpec | None = None
        self._scoring: PegScoring | WireScoring | None = None
        self._run_started_ns = 0
        self._path_mm = 0.0
        self._last_tcp: np.ndarray | None = None
        self._state: ArmState | None = None
        self._snapshot: dict[str, Any] = {}
        self._events: deque[dict] = deque(maxlen=200)
        self.results: deque[RunResult] = deque(maxlen=50)
        self._last_seq: int | None = None
        self._signal = np.zeros(4)
        self._cmd = np.zeros(4)
        self._counts: tuple[int, ...] | None = None
        self._tared_now: np.ndarray | None = None
        self._now = 0  # the current tick's time: requests run inside the tick and share it
        self.errors = 0
        self._last_err: str | None = None
        self._last_err_ns = 0
        self._last_tm: Any = None  # the input frame mapped last (identity: new frame or not)
        self._neutral = False
        self._vel = np.zeros(4)
        # figures
        self.ticks = 0
        self.missed = 0
        self._tick_us: deque[float] = deque(maxlen=20_000)
        self.latency_ns: deque[int] = deque(maxlen=self.config.latency_window)
        self._t_fig = clock()
        self.watchdog = Watchdog(self.config.watchdog)
        self._tick_figures = TickFigures(clock())
        self.window = FigureWindow()  # the last second and minute (fed by the loop, read by figures())
        self._frames_new = 0  # input frames that reached the loop this tick (by seq), for the figures
        self._recorded = False
        self._latency_now: int | None = None
        self._late_ns: int | None = None  # how long after its deadline this tick started (the watchdog's input)
        self._served = False  # this tick performed requests
        self._last_late: dict[str, Any] | None = None  # the watchdog's last stop
        self._geom = DEFAULT_GEOMETRY
        self.statics = StaticsFastPath(self._geom)  # the loop's own (it keeps the last pose)
        self._peg_spec = load_peg_board()
        self._wire_boards = load_wire_boards()

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self, timeout: float = 20.0) -> Teleop:
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._main, name="control", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TeleopError("the control thread did not start")
        if self._startup_error is not None:
            raise TeleopError(f"the control thread failed to start: {self._startup_error}")
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None

    # --- requests (any thread) -------------------------------------------------------------------
    def _call(self, fn: Callable[[Arm], Any], timeout: float = 5.0) -> Any:
        if self._thread is None or not self._thread.is_alive():
            raise TeleopError("the control loop is not running")
        if threading.get_ident() == self._thread.ident and self._arm is not None:
            return fn(self._arm)  # asked from the tick itself (a pre_tick hook): perform it now
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._requests.append((fn, fut))
        try:
            return fut.result(timeout)
        except concurrent.futures.TimeoutError:
            fut.cancel()  # a late tick must not still perform it
            raise TeleopError("the control loop did not answer in time") from None

    def start_run(self, spec: RunSpec, *, mapping: MappingChoice | None = None) -> dict:
        """Load the task's board, put the tool at its start, and start scoring on the next tick.

        `mapping` (signal function, name, zero region) is applied in the same tick as the start, so a
        refused start changes nothing and a running trial's mapping never changes under it."""

        def do(arm: Arm) -> dict:
            if self._run is not None:
                raise TeleopError(f"a {self._run.task} {self._run.kind} is already running; stop it first")
            if mapping is not None:
                self._apply_mapping(*mapping)
            return self._do_start(arm, spec)

        return self._call(do, timeout=move_timeout(self.config))

    def stop_run(self, reason: str = "stopped by the experimenter", *, trial_id: int | None = None,
                 detach: bool = False, by: str = "experimenter") -> RunResult | None:
        """Stop the run in progress (only if it is `trial_id`'s, when given); None when none was.

        `detach`: the trial's record is being ended elsewhere (the caller writes the returned result's
        measures to it), so the result is not written by `on_finish`. `by`: who stopped it."""

        def do(arm: Arm) -> RunResult | None:
            if trial_id is not None and (self._run is None or self._run.trial_id != trial_id):
                return None
            out = self._finish(self._now, status="stopped", reason=reason, by=by, detached=detach)
            return out

        return self._call(do)

    def hold(self, reason: str) -> None:
        """Keep the arm still until the input has been neutral (thread-safe; next tick)."""
        self.gate.hold(reason=reason)

    @property
    def peg_spec(self) -> Any:
        return self._peg_spec

    @property
    def wire_boards(self) -> dict[str, Any]:
        return self._wire_boards

    def estop(self, source: str = "experimenter") -> None:
        self.gate.estop(source=source)  # thread-safe; takes effect at the next tick

    def set_tare(self, tare: Tare | None) -> None:
        """Nothing to do: this loop reads the station's tared newtons (`tared`), which use its tare."""

    def reset_estop(self, source: str = "experimenter") -> None:
        self.gate.reset_estop(source=source)

    def reset_arm(self) -> dict:
        def do(arm: Arm) -> dict:
            if self._run is not None:
                raise TeleopError("a run is in progress: stop it before resetting the arm")
            self._state = arm.reset()
            self._last_tcp = None
            self.gate.hold(reason="arm reset")
            return {"tcp_mm": list(self._state.tcp_mm)}

        return self._call(do, timeout=move_timeout(self.config))

    def set_interface(self, interface: Interface) -> None:
        if interface not in ("pedal", "buttons"):
            raise ValueError("interface must be pedal or buttons")

        def do(arm: Arm) -> None:
            if self._run is not None:
                raise TeleopError("a run is in progress: the interface is fixed until it ends")
            if interface != self._interface:
                self._interface = interface
                self._last_tm = None
                self.gate.hold(reason=f"interface changed to {interface}")

        self._call(do)

    def set_mapping(self, signal_fn: SignalFn | None, *, name: str, zero: ZeroRegion | None = None) -> None:
        """Use a subject's fitted mapping (tared cells -> command); None returns to statics."""

        def do(arm: Arm) -> None:
            if self._run is not None:
                raise TeleopError("a run is in progress: the mapping is fixed until it ends "
                                  "(it applies from the next run)")
            self._apply_mapping(signal_fn, name, zero)

        self._call(do)

    def _apply_mapping(self, signal_fn: SignalFn | None, name: str, zero: ZeroRegion | None) -> None:
        self._signal_fn = signal_fn
        self._mapping_name = name if signal_fn is not None else "statics"
        self._rate_law = ForceRateLaw().with_zero(zero) if zero is not None else ForceRateLaw()
        self._last_tm = None  # map the next frame afresh
        self.gate.hold(reason=f"mapping changed to {self._mapping_name}")

    def set_button_level(self, level: int) -> None:
        law = ButtonLaw(self.config.buttons, level=level)  # validates the level here, on the caller

        def do(arm: Arm) -> None:
            if self._run is not None:
                raise TeleopError("a run is in progress: the speed level is chosen before it (SPEC §2)")
            self._button_law = law
            self._button_level = level
            self._last_tm = None

        self._call(do)

    # --- reading (any thread) --------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        return self._snapshot

    def events(self) -> list[dict]:
        return list(self._events)

    def reset_figures(self) -> None:
        """Start the tick and latency figures afresh (benchmarks measure a window)."""
        self._call(lambda arm: self._reset_figures())

    def _reset_figures(self) -> None:
        self.ticks = self.missed = 0
        self._tick_us.clear()
        self.latency_ns.clear()
        self._t_fig = self._clock()
        self.window.reset()

    def figures(self) -> dict[str, Any]:
        tick = np.asarray(self._tick_us) if self._tick_us else np.zeros(1)
        lat = np.asarray(self.latency_ns) / 1e6 if self.latency_ns else np.zeros(1)
        span_s = max((self._clock() - self._t_fig) / 1e9, 1e-9)
        return {
            "ticks": self.ticks, "ticks_per_s": self.ticks / span_s, "missed_deadlines": self.missed,
            "missed_fraction": self.missed / self.ticks if self.ticks else 0.0,
            "tick_us_p50": float(np.percentile(tick, 50)), "tick_us_p99": float(np.percentile(tick, 99)),
            "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p99": float(np.percentile(lat, 99)),
            "late_stops": self.watchdog.trips, **self.window.figures(),
        }

    # --- the thread ------------------------------------------------------------------------------
    def _make_arm(self) -> Arm:
        if self.config.arm_link is not None:
            return EgmArm(self.config.arm, self.config.arm_link)
        from app.sim.arm import ArmSim  # pybullet: only a loop that simulates the arm loads it

        return ArmSim(self.config.arm)

    def _main(self) -> None:
        try:
            arm = self._make_arm()
            arm.load_board(self._peg_spec.board(0))
            # an arm over EGM is where its controller says, from its first message on
            self._state = None if isinstance(arm, EgmArm) else arm.reset()
            self._arm = arm
        except BaseException as exc:  # report to start(), never die silently
            self._startup_error = exc
            self._ready.set()
            log.exception("control thread failed to start")
            return
        self._ready.set()
        self._tick_figures = TickFigures(self._clock())  # the first second starts with the first tick
        try:
            if isinstance(arm, EgmArm):
                self._loop_clocked_by_arm(arm)
            else:
                self._loop_periodic(arm)
        finally:
            try:
                if self._run is not None:
                    self._finish(self._clock(), status="interrupted", reason="station stopping")
            finally:
                arm.close()
                while self._requests:
                    _, fut = self._requests.popleft()
                    if fut.set_running_or_notify_cancel():
                        fut.set_exception(TeleopError("the control loop stopped"))

    def _loop_periodic(self, arm: ArmSim) -> None:
        """The simulated arm: a tick every 1/rate_hz on absolute deadlines."""
        period = int(1e9 / self.config.rate_hz)
        deadline = self._clock()
        last = deadline
        excused = False
        due: int | None = None  # a tick's due time from before a resync (the watchdog measures from it)
        while not self._stop.is_set():
            scheduled = deadline if due is None else due  # when this tick was due
            due = None
            deadline += period
            now = self._clock()
            self._late_ns = now - scheduled
            if excused:  # the last tick served a request (a board load): its own time, not a stall
                excused = False
                self._late_ns = None
            else:
                late = self.watchdog.observe(self._late_ns, period)
                if late is not None:
                    self._late_stop(now, late)
            dt = min(max((now - last) / 1e9, 0.2 / self.config.rate_hz), 3.0 / self.config.rate_hz)
            last = now
            tick_us = self._timed_tick(arm, now, dt)
            self._tick_us.append(tick_us)
            self.ticks += 1
            after = self._clock()
            missed = after > deadline
            self._count_figures(now, tick_us, missed)
            if missed:
                self.missed += 1
                if self._served:  # a request's work (loading a board) is not the loop falling behind
                    excused, deadline = True, after
                elif after - deadline > 20 * period:  # a long stall: resync instead of bursting
                    due, deadline = deadline, after
                continue
            self._wait_until(deadline)

    def _loop_clocked_by_arm(self, arm: EgmArm) -> None:
        """An arm over EGM: one tick per controller message, answered in the tick (SPEC §8).

        Between messages the loop waits on the arm's socket (the control process reads the serial ports
        meanwhile) and, every 10 ms of silence, still serves requests and publishes; a controller
        silent for `lost_after_s` is a lost arm (SPEC §9): the arm is held and a run is interrupted.
        A tick "misses" when its answer leaves more than one cycle after the message was read; messages
        superseded in the socket before the loop read them are never answered and count as missed too."""
        cycle = round(ROBOT_CYCLE_S * 1e9)
        lost_ns = round(arm.link_config.lost_after_s * 1e9)
        idle_ns = 10_000_000
        self._publish_every = 4  # snapshots at 62.5 Hz (views draw at 30 Hz)
        arm.waiter = self._wait_readable  # a move to a start keeps reading the serial ports too
        prev_t: int | None = None
        prev_tm: int | None = None
        skipped = 0
        next_idle = self._clock() + idle_ns
        while not self._stop.is_set():
            self._wait_readable(arm.fileno(), min(next_idle, self._clock() + idle_ns))
            # read even when the wait timed out: after a stall of this process (not of the controller) its
            # messages are waiting, and the arm is not lost; the watchdog sees the late tick instead
            msg = arm.wait(0.0)
            now = self._clock()
            if msg is None:
                silent = arm.silent_ns(now)
                if arm.connected and silent is not None and silent >= lost_ns:
                    self._arm_lost(arm, now, silent)
                    prev_t = prev_tm = None  # the next message starts a new session: not a late tick
                if now >= next_idle:
                    next_idle = now + idle_ns
                    try:
                        self._idle(arm, now)
                    except Exception as exc:
                        self._tick_failed(exc)
                continue
            next_idle = now + idle_ns
            self._late_ns = None if prev_t is None else msg.t_ns - prev_t - cycle
            if self._late_ns is not None and not self._served:
                late = self.watchdog.observe(self._late_ns, cycle)
                if late is not None:
                    self._late_stop(now, late)
            step_ms = None if prev_tm is None else (msg.tm_ms - prev_tm) % (1 << 32)
            dt = ROBOT_CYCLE_S if not step_ms or step_ms > 1000 else step_ms / 1000.0
            dt = min(dt, 5 * ROBOT_CYCLE_S)
            prev_t, prev_tm = msg.t_ns, msg.tm_ms
            self._timed_tick(arm, now, dt)
            answered = arm.answered_ns if arm.answered_seqno == msg.seqno else None
            answer_ns = (answered if answered is not None else self._clock()) - msg.t_ns
            self._tick_us.append(answer_ns / 1e3)  # on an EGM arm a tick's time is message -> answer
            self.ticks += 1
            now_skipped = arm.link.skipped
            superseded, skipped = now_skipped - skipped, now_skipped
            missed = (answer_ns > cycle and not self._served) or superseded > 0
            self._count_figures(now, answer_ns / 1e3, missed)
            if missed:
                self.missed += 1 + superseded

    def _timed_tick(self, arm: Arm, now: int, dt: float) -> float:
        """One tick, whatever it raises (a bug must not leave the arm moving or kill the loop); its µs."""
        t0 = time.perf_counter()
        try:
            self._tick(arm, now, dt)
        except Exception as exc:
            self._tick_failed(exc)
        return (time.perf_counter() - t0) * 1e6

    def _idle(self, arm: EgmArm, now: int) -> None:
        """No message: serve requests (they fail if they need the arm) and keep the snapshot current."""
        self._now = now
        self._serve(arm)
        if self._state is None:
            self._state = arm.model_state()
        self._publish(now, self._state)

    def _arm_lost(self, arm: EgmArm, now: int, silent_ns: int) -> None:
        arm.mark_lost()
        reason = f"lost arm: no EGM message from the controller for {silent_ns / 1e6:.0f} ms"
        self.gate.hold(reason=reason)
        log.warning("%s; the arm holds and a running trial is interrupted", reason)
        self._emit("arm_lost", {"reason": reason})
        if self._run is not None:
            self._finish(now, status="interrupted", reason=reason)

    def served_request(self) -> None:
        """A pre_tick hook performed a request on this tick: its time does not count against the loop."""
        self._served = True

    def _late_stop(self, now: int, reason: str) -> None:
        """The loop fell behind: hold the arm through the gate (this very tick) until the input is neutral."""
        self.gate.hold(reason=f"watchdog: {reason}")
        self._last_late = {"t_ns": now, "reason": reason}
        self._tick_figures.late_stop()
        log.warning("control watchdog: %s; the arm holds until neutral input", reason)
        self._emit("watchdog", {"reason": reason})

    def _count_figures(self, now: int, tick_us: float, missed: bool) -> None:
        lat = self._latency_now
        late = self._late_ns
        closed = self._tick_figures.tick(now, tick_us=tick_us, missed=missed,
                                         latency_us=None if lat is None else lat / 1e3,
                                         late_us=None if late is None else late / 1e3,
                                         frames=self._frames_new, recorded=self._recorded)
        self._frames_new, self._recorded, self._latency_now = 0, False, None
        if closed is not None:
            self.window.add(closed)
            if self._on_figures is not None:
                try:
                    self._on_figures(closed)
                except Exception:
                    log.exception("figures callback failed")

    def _tick_failed(self, exc: Exception) -> None:
        self.errors += 1
        self.gate.estop(source="control error")
        self._cmd = np.zeros(4)
        key = repr(exc)
        now = self._clock()
        if key != self._last_err or now - self._last_err_ns > 1_000_000_000:  # at most 1/s per error
            log.exception("control tick failed; e-stop and the run is interrupted")
            self._emit("control_error", {"error": key})
            self._last_err, self._last_err_ns = key, now
        if self._run is not None:
            try:
                self._finish(self._clock(), status="interrupted", reason=f"control error: {exc}")
            except Exception:
                log.exception("could not close the run after a control error")
                self._run, self._scoring = None, None

    def _tick(self, arm: Arm, now: int, dt: float) -> None:
        self._now = now
        # an arm over EGM is answered first and the requests and the hand-over come after: the answer
        # waits for nothing but the input (an e-stop queued now takes the next message, 4 ms on)
        answer_first = isinstance(arm, EgmArm)
        if not answer_first:
            self._serve(arm)

        cmd, fresh_ns, connected, neutral, new_frame_ns = self._input(now)
        prev = self._state
        in_ws = None if prev is None else not prev.outside_workspace
        gated = self.gate.filter(now, cmd, input_fresh_ns=fresh_ns, link_connected=connected,
                                 neutral=neutral, in_workspace=in_ws)
        for ev in gated.events:
            self._emit_safety(ev)
        self._cmd = gated.cmd
        if self.gate.stopped:  # a stop holds the arm where it is: no lagging move finishes after it
            arm.hold()
        state = arm.step(gated.cmd, dt)
        if new_frame_ns is not None:
            self._latency_now = self._clock() - new_frame_ns
            self.latency_ns.append(self._latency_now)
        self._state = state
        if answer_first:
            self._serve(arm)
            state = self._state  # a request (a run's start) may have moved the arm
        tcp = np.asarray(state.tcp_mm)
        # (a run a request started in this very tick, after an EGM arm's answer, begins with the next one)
        if self._run is not None and self._scoring is not None and now >= self._run_started_ns:
            if self._last_tcp is not None:
                self._path_mm += float(np.linalg.norm(tcp - self._last_tcp))
            self._last_tcp = tcp
            if self.board is None:
                self._scoring.feed_all(state.events, now)
            else:
                self._feed_board(self._scoring, state.events, now)
            self._scoring.tick(now)
            self._emit_measures()
            if self._on_sample is not None:
                self._record_sample(now, state)
                self._recorded = True
            if self._run_done():
                self._finish(now, status="completed")
            elif self._practice_over(now):
                self._finish(now, status="completed", reason="practice time over")
        if self.ticks % self._publish_every == 0:
            self._publish(now, state)

    def _serve(self, arm: Arm) -> None:
        """The tick's first part: the pre-tick hook (the control process's hand-over) and the requests."""
        self._served = False
        if self._pre_tick is not None:
            self._pre_tick()
        self._served = self._served or bool(self._requests)
        while self._requests:
            fn, fut = self._requests.popleft()
            if not fut.set_running_or_notify_cancel():
                continue  # its caller gave up waiting
            try:
                fut.set_result(fn(arm))
            except ArmLinkError as exc:  # the arm could not do it: refused, like any request (409)
                fut.set_exception(TeleopError(str(exc)))
            except Exception as exc:
                fut.set_exception(exc)

    def _input(self, now: int) -> tuple[np.ndarray, int | None, bool, bool, int | None]:
        """(command, freshest frame time, link connected, neutral, arrival of a frame new this tick).

        Mapping and rate law run once per new frame (frames come at the device rate, ticks at the
        loop's); between frames the last command is held, and the gate sees the frame's age."""
        link = self.buttons if self._interface == "buttons" else self.pedal
        tm = link.latest if link is not None else None
        if link is None or tm is None:
            self._last_tm = None
            return np.zeros(4), None, link is not None and link.connected, self._interface == "buttons", None
        new = None
        if tm is not self._last_tm:
            self._last_tm = tm
            # frames that reached the link since the last one mapped (the loop maps only the newest)
            step = tm.msg.seq - self._last_seq if self._last_seq is not None else 1
            self._frames_new += step if 0 < step <= 1000 else 1
            self._last_seq = tm.msg.seq
            new = tm.t_ns
            if self._interface == "buttons":
                mask = cast("Buttons", tm.msg).mask  # the buttons link publishes only BUTTONS frames
                self._mask = mask
                self._signal = np.zeros(4)
                self._vel, self._neutral = self._button_law.command(mask), mask == 0
            else:
                adc = cast("Sample", tm.msg).adc  # the pedal link publishes only SAMPLE frames
                tared = self._tared(adc)
                self._counts, self._tared_now = adc, tared
                if self._signal_fn is not None:
                    self._signal = np.asarray(self._signal_fn(tared), float)
                else:
                    self._signal = self._statics(tared)
                one = getattr(self._rate_law, "command_one", None)
                if one is not None:  # the linear laws' scalar path (same numbers, a fraction of the cost)
                    vel, self._neutral = one(self._signal.tolist())
                    self._vel = np.asarray(vel)
                else:
                    self._vel = self._rate_law.command(self._signal)
                    self._neutral = bool(self._rate_law.is_neutral(self._signal))
        return self._vel, tm.t_ns, link.connected, self._neutral, new

    def _statics(self, tared: np.ndarray) -> np.ndarray:
        """Statics command for the tick: the exact model in scalar form, warm-started from the last
        sample's pose (`hardware.pedal.fast_statics`: a few µs, not the batch model's ~120-400)."""
        return self.statics(tared)

    # --- runs ------------------------------------------------------------------------------------
    def _do_start(self, arm: Arm, spec: RunSpec) -> dict:
        if self._run is not None:
            raise TeleopError(f"a {self._run.task} {self._run.kind} is already running; stop it first")
        if spec.interface not in ("pedal", "buttons"):
            raise ValueError("interface must be pedal or buttons")
        if (self.pedal if spec.interface == "pedal" else self.buttons) is None:
            raise TeleopError(f"the station has no {spec.interface} (its port is 'none')")
        now = self._now  # (an EGM arm's run starts once the arm is at its start: below)
        if spec.task == "peg":
            board = self._peg_spec.board(spec.arrangement)
            arm.set_tool("pin")
            arm.load_board(board)
            state = arm.reset(tcp_mm=arm.config.home_tcp_mm)
            now = self._started_at(arm)
            if spec.time_limit_s is None:
                raise ValueError("a peg run needs a time limit (the study definition's tasks.peg.time_limit_s)")
            scoring: PegScoring | WireScoring = PegScoring(replace(
                PegScoringConfig(), time_limit_s=spec.time_limit_s, led_start=spec.led_start,
                wrong_areas=spec.wrong_areas))
            scoring.start(now)
        elif spec.task == "wire":
            name = spec.wire_path or next(iter(self._wire_boards))
            if name not in self._wire_boards:
                raise ValueError(f"unknown wire path {name!r}; one of {', '.join(self._wire_boards)}")
            wboard = self._wire_boards[name]
            arm.set_tool("ring")
            arm.load_board(wboard)
            state = arm.reset(tcp_mm=wboard.start_tcp_mm(spec.start_plate))
            now = self._started_at(arm)
            scoring = WireScoring()
            scoring.start(now, on_plate=spec.start_plate)
            spec = replace(spec, wire_path=name)  # the path it actually ran on, for the record
        else:
            raise ValueError("task must be peg or wire")
        if spec.interface != self._interface:
            self._last_tm = None
        self._interface = spec.interface
        self.gate.hold(reason=f"{spec.task} {spec.kind} starting")  # the tool was just put at its start
        self._state = state
        self._run, self._scoring = spec, scoring
        self._run_started_ns = now
        if self.board is not None:
            self._board_frames.clear()
            latest = self.board.latest
            self._board_events.restart(None if latest is None else cast("protocol.Board", latest.msg))
            if spec.task == "peg":  # A3.4.1: every LED on, or every LED off, at the start
                self.board.send(protocol.SetLeds(protocol.PEG_MASK_ALL if spec.led_start == "on" else 0))
        self._measures_sent = 0
        self._path_mm = 0.0
        self._last_tcp = np.asarray(state.tcp_mm)
        self._emit("run_started", {"task": spec.task, "interface": spec.interface, "run_kind": spec.kind,
                                   "trial_id": spec.trial_id, "arrangement": spec.arrangement,
                                   "wire_path": spec.wire_path, "start_plate": spec.start_plate,
                                   "duration_s": spec.duration_s})
        self._publish(now, state)
        return {"started_ns": now, "tcp_mm": list(state.tcp_mm), "wire_path": spec.wire_path,
                "start_plate": spec.start_plate if spec.task == "wire" else None,
                "finish_plate": spec.finish_plate, "tool": spec.tool,
                "arrangement": spec.arrangement if spec.task == "peg" else None}

    def _feed_board(self, scoring: PegScoring | WireScoring, sim_events: tuple, now: int) -> None:
        """Presses and wire contacts from the board's frames (each at its arrival, never before what the
        scoring has seen: frames of one read are dated by the device's clock, so one can be older than the
        last tick; nor after this tick); the simulation's other contacts (wrong hits, the wire's plates)."""
        t_last = scoring.last_ns or 0  # (an event before the scoring starts is ignored by it)
        while self._board_frames:
            tm = self._board_frames.popleft()
            for t_ns, ev in self._board_events.feed(cast("protocol.Board", tm.msg), tm.t_ns):
                t_last = min(max(t_ns, t_last), now)
                scoring.feed(ev, t_last)
        for ev in sim_events:
            if not isinstance(ev, SIM_TWINS_OF_BOARD_EVENTS):
                scoring.feed(ev, now)

    def _started_at(self, arm: Arm) -> int:
        """When a run starts: this tick for the simulated arm (put at its start at once), the end of the
        move for an arm over EGM (driven there; the tick it began in belongs to before the run)."""
        return self._clock() if isinstance(arm, EgmArm) else self._now

    def _run_done(self) -> bool:
        s = self._scoring
        return s is not None and s.phase == "completed"

    def _practice_over(self, now: int) -> bool:
        spec = self._run
        return (spec is not None and spec.kind == "practice" and spec.duration_s is not None
                and now - self._run_started_ns >= spec.duration_s * 1e9)

    def _emit_measures(self) -> None:
        """Record each wrong hit (peg) and each closed collision (wire) as it happens, with its own time:
        a run that never finishes (a crash) keeps what it measured, and each has its moment."""
        s = self._scoring
        if isinstance(s, PegScoring):
            if s.wrong_hit_count > self._measures_sent:
                for hit in s.wrong_hits[self._measures_sent:]:
                    self._emit("wrong_hit", {"t_ns": hit.t_ns, "task_clock_s": hit.clock_s, "kind_of_hit": hit.kind,
                                             "body": hit.body, "t_s": hit.t_s})
                self._measures_sent = s.wrong_hit_count
        elif isinstance(s, WireScoring):
            if s.collision_count > self._measures_sent:
                for c in s.intervals[self._measures_sent:]:
                    self._emit("collision", {"t_ns": c.start_ns, "task_clock_s": c.start_s, "end_ns": c.end_ns,
                                             "end_s": c.end_s, "duration_s": c.duration_s,
                                             "closed_by_finish": c.closed_by_finish})
                self._measures_sent = s.collision_count

    def _finish(self, now: int, *, status: Literal["completed", "stopped", "interrupted"],
                reason: str = "", by: str = "station", detached: bool = False) -> RunResult | None:
        spec, scoring = self._run, self._scoring
        if spec is None or scoring is None:
            return None
        now = max(now, self._run_started_ns)  # stopped in the tick that started it: at its start
        if status != "completed":
            scoring.abort(max(now, self._now))
        self._emit_measures()  # a collision still open is closed by the abort: it is recorded too
        res = scoring.result().to_dict()
        if reason:
            res["stop_reason"] = reason
        res["stopped_by"] = by
        # where the presses and wire contacts came from: the task board's Mega (or virtual board) or pybullet
        res["contacts_from"] = "board" if self.board is not None else "simulation"
        res["task_clock_s"] = scoring.clock_s(now)
        if detached:
            spec = replace(spec, trial_id=None)  # the caller writes it to the trial; on_finish must not
        out = RunResult(spec=spec, status=status, result=res, started_ns=self._run_started_ns, ended_ns=now,
                        path_length_mm=self._path_mm, trial_id=self._run.trial_id if self._run else None)
        self._run, self._scoring = None, None
        self.results.append(out)
        self._emit("run_finished", {"task": spec.task, "interface": spec.interface, "status": status,
                                    "trial_id": out.trial_id, "reason": reason})
        if self._on_finish is not None:
            try:
                self._on_finish(out)
            except Exception:
                log.exception("recording the run's result failed")
        return out

    # --- output ----------------------------------------------------------------------------------
    def _record_sample(self, now: int, state: ArmState) -> None:
        """What drove the arm this tick (pedal counts and tared N, or the button mask and speed level),
        the mapped signal (pedal) and the gated command actually sent, and where the arm went."""
        on_sample = self._on_sample
        if on_sample is None:  # the tick calls this only when there is a sample callback
            return
        try:
            pedal = self._interface == "pedal"
            on_sample({"t_ns": now, "trial_id": self._run.trial_id if self._run else None,
                             "seq": self._last_seq, "counts": self._counts if pedal else None,
                             "tared": self._tared_now if pedal else None,
                             "buttons": None if pedal or self._mask is None else (self._mask, self._button_level),
                             "signal": self._signal.tolist() if pedal else None, "cmd": self._cmd.tolist(),
                             "tcp_mm": state.tcp_mm, "yaw_rad": state.tool_yaw_rad, "q_rad": state.q_rad})
        except Exception:
            log.exception("sample callback failed")

    def _emit(self, kind: str, payload: dict) -> None:
        ev = {"t_ns": self._clock(), "kind": kind, "trial_id": self._run.trial_id if self._run else None}
        if self._scoring is not None:
            ev["task_clock_s"] = self._scoring.clock_s(self._now)  # 0 until the task clock starts
        ev.update(payload)
        self._events.append(ev)
        if self._on_event is not None:
            try:
                self._on_event(kind, ev)
            except Exception:
                log.exception("event callback failed")

    def _emit_safety(self, ev: SafetyEvent) -> None:
        self._emit(f"safety_{ev.kind}", {"reason": ev.reason, "detail": ev.detail})

    def _publish(self, now: int, state: ArmState) -> None:
        snap: dict[str, Any] = {
            "t_ns": now, "ticks": self.ticks, "interface": self._interface, "mapping": self._mapping_name,
            "tcp_mm": list(state.tcp_mm), "tool_yaw_rad": state.tool_yaw_rad, "q_rad": list(state.q_rad),
            "tcp_velocity_mm_s": list(state.tcp_velocity_mm_s), "signal": self._signal.tolist(),
            "command": self._cmd.tolist(),
            "flags": {"limited": state.limited, "singular": state.singular,
                      "outside_workspace": state.outside_workspace, "blocked": state.blocked},
            "safety": {"stopped": self.gate.stopped, "estop": self.gate.estopped,
                       "reasons": sorted(self.gate.reasons), "latched_by": self.gate.latched_by},
            # the console's line on the loop's own timing: how often it stopped the arm, and the last why
            "watchdog": {"stops": self.watchdog.trips, "last": self._last_late,
                         "bound_ms": self.config.watchdog.late_after_ms, "late_run": self.config.watchdog.late_run},
            "arm": self._arm.status() if isinstance(self._arm, EgmArm) else {"kind": "virtual", "connected": True},
            "run": None,
        }
        if self._run is not None and self._scoring is not None:
            live = self._scoring.live(now)
            elapsed = (now - self._run_started_ns) / 1e9
            snap["run"] = {"task": self._run.task, "kind": self._run.kind, "trial_id": self._run.trial_id,
                           "arrangement": self._run.arrangement, "wire_path": self._run.wire_path,
                           "time_limit_s": self._run.time_limit_s if self._run.task == "peg" else None,
                           "elapsed_s": elapsed, "path_mm": self._path_mm, **live}
            if self._run.duration_s is not None:  # the practice countdown
                snap["run"]["duration_s"] = self._run.duration_s
                snap["run"]["remaining_s"] = max(0.0, self._run.duration_s - elapsed)
        self._snapshot = snap
        if self._on_snapshot is not None:
            self._on_snapshot(snap)


def move_timeout(config: TeleopConfig) -> float:
    """How long a request that moves the arm to a start may take: a real arm is driven there."""
    return 5.0 if config.arm_link is None else 5.0 + config.arm_link.start_timeout_s


def _sleep_until(deadline_ns: int) -> None:
    time.sleep(max(deadline_ns - time.monotonic_ns(), 0) / 1e9)


def _select_until(fd: int, deadline_ns: int) -> bool:
    """Wait until `fd` is readable (True) or the deadline passes (False)."""
    ready, _, _ = select.select([fd], [], [], max(deadline_ns - time.monotonic_ns(), 0) / 1e9)
    return bool(ready)
