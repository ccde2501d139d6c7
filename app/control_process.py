"""The control loop in a process of its own, so the 1 kHz tick never waits for the web server's GIL.

pybullet holds the GIL during its calls, and a Python thread beside busy threads (uvicorn, the
recorder, the viewer feeder) misses most 1 kHz deadlines; in a child process it misses few (see
`tests/benchmarks/bench_loop.py`). So this module runs `app.teleop.Teleop` in a spawned child that
owns everything on the tick's path:

- ports: the child opens the pedal and button serial ports itself (`hardware.polled.PolledLink`) and,
  between ticks, waits on their descriptors until the next deadline: a frame is stamped when it
  arrives and mapped on the next tick, with no hop through the web process. Its one busy thread runs
  the links, the loop, the requests and the hand-over (the lifeline thread only waits);
- the web process holds a `hardware.polled.LinkMirror` for each port, fed every frame and the link's
  counters by the child, so link state, reconnects, tare, `/ws/live` and full-rate captures work as
  they did; it never opens a port and never touches pybullet;
- requests: `TeleopProcess` has Teleop's public methods; each is sent over a pipe, performed by the
  child on its loop, and answered (errors come back as `TeleopError` / `ValueError`); e-stop, hold and
  tare go on a control queue the child drains first thing in every tick;
- results: frames, snapshots (100 Hz), figures, events, finished runs and batched samples go back on
  one non-blocking pipe (`Outbox`): the child never waits for the web process. When the pipe is full
  the child keeps records and frames in memory, in order, until it drains, and keeps only the newest
  snapshot (snapshots may drop, records never do). A pump thread here hands them to the station.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import multiprocessing as mp
import os
import pickle
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from app.control.watchdog import FigureWindow
from app.teleop import MappingChoice, RunResult, RunSpec, TeleopConfig, TeleopError, move_timeout
from hardware import lifeline, priority, protocol
from hardware.link import TimedMessage
from hardware.pedal.calibration import Calibration, Tare
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.pedal.tare import TareCollector
from hardware.polled import LinkMirror, LinkPoller, PolledLink

log = logging.getLogger(__name__)

SAMPLE_BATCH = 20  # samples per message back to the parent: 50 messages/s at 1 kHz
FRAMES_EVERY_S = 0.02  # frames to the web process in batches this often (its mirrors are 20 ms behind at most)
STATUS_EVERY_S = 0.1  # link counters to the web process this often (and at once on connect/disconnect)
PIPE_BYTES = 1 << 20  # the hand-over pipe's kernel buffer: about 1 s of everything at 1 kHz
_LEN = struct.Struct("<I")


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """What the child needs to open a port as the station would."""

    name: str
    url: str
    kind: int
    baudrate: int
    desired_rate_hz: int | None
    stale_after_s: float
    retry_s: float

    @classmethod
    def of(cls, link: LinkMirror) -> LinkSpec:
        return cls(name=link.name, url=link.url, kind=link.kind, baudrate=link.baudrate,
                   desired_rate_hz=link.desired_rate_hz, stale_after_s=link.stale_after_ns / 1e9,
                   retry_s=link.retry_s)


class LinkView:
    """A bare FrameSource (the newest frame and the connection state), for loops fed by hand (tests)."""

    def __init__(self) -> None:
        self.latest: TimedMessage | None = None
        self.connected = False


class Outbox:
    """Length-prefixed pickles on a non-blocking pipe: `put` never blocks and never drops.

    What the pipe cannot take now waits here, in order, for the next `flush`; a snapshot waits only
    while nothing else does and is replaced by a newer one (the oldest snapshot is the one dropped)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, 1031, PIPE_BYTES)  # F_SETPIPE_SZ: room for a slow reader's second
        self._buf = bytearray()
        self._snap: Any = None
        self.snapshots_dropped = 0
        self.peak_backlog = 0  # bytes that had to wait here at most (the web process was slow)

    def put(self, msg: Any) -> None:
        data = pickle.dumps(msg, pickle.HIGHEST_PROTOCOL)
        self._buf += _LEN.pack(len(data))
        self._buf += data

    def put_snapshot(self, msg: Any) -> None:
        if self._snap is not None:
            self.snapshots_dropped += 1
        self._snap = msg

    def flush(self) -> None:
        """Write what waits; the newest snapshot follows once everything before it is out."""
        while True:
            if not self._buf:
                if self._snap is None:
                    return
                self.put(self._snap)
                self._snap = None
            try:
                n = os.write(self.fd, self._buf)
            except BlockingIOError:
                self.peak_backlog = max(self.peak_backlog, len(self._buf))
                return
            del self._buf[:n]

    def close(self) -> None:
        """Everything still waiting goes out (blocking), then the pipe closes: the reader sees its end."""
        if self._snap is not None:
            self.put(self._snap)
            self._snap = None
        os.set_blocking(self.fd, True)
        with contextlib.suppress(OSError):
            view = memoryview(self._buf)
            while view:
                view = view[os.write(self.fd, view):]
        os.close(self.fd)


def read_messages(fd: int, handle: Callable[[Any], None]) -> None:
    """Read an `Outbox` pipe to its end, calling `handle` with each message in order."""
    buf = bytearray()
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except InterruptedError:
            continue
        if not chunk:
            return
        buf += chunk
        start = 0
        while len(buf) - start >= _LEN.size:
            (n,) = _LEN.unpack_from(buf, start)
            if len(buf) - start - _LEN.size < n:
                break
            handle(pickle.loads(buf[start + _LEN.size:start + _LEN.size + n]))
            start += _LEN.size + n
        del buf[:start]


class TeleopProcess:
    """The ControlLoop contract (`app/loop.py`), with the loop and the serial ports in a child process.

    `pedal` and `buttons` are the web process's mirrors of the ports the child opens (None: no such
    device); they are fed every frame and the links' counters."""

    def __init__(
        self,
        *,
        pedal: LinkMirror | None,
        buttons: LinkMirror | None,
        config: TeleopConfig,
        board: LinkMirror | None = None,
        calibration: Calibration | None = None,
        geometry: PedalGeometry = DEFAULT_GEOMETRY,
        on_sample: Callable[[dict], None] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
        on_finish: Callable[[RunResult], None] | None = None,
        nice: int | None = None,
    ) -> None:
        """`nice`: the child's nice value (`hardware.priority`; None keeps this process's)."""
        from app.sim.boards import load_peg_board, load_wire_boards

        self.config = config
        self.pedal, self.buttons = pedal, buttons
        self.board = board
        self._mirrors = {link.name: link for link in (pedal, buttons, board) if link is not None}
        self._kinds = {"pedal": pedal, "buttons": buttons, "board": board}
        self._on_sample, self._on_event, self._on_finish = on_sample, on_event, on_finish
        self.peg_spec = load_peg_board()
        self.wire_boards = load_wire_boards()
        ctx = mp.get_context("spawn")
        self._ctl = ctx.Queue()
        self._out_r, out_w = ctx.Pipe(duplex=False)
        self._out_w = out_w
        self._req, child_req = ctx.Pipe()
        specs = {role: LinkSpec.of(link) if link is not None else None for role, link in self._kinds.items()}
        self._proc = ctx.Process(target=_child_main, name="control",
                                 args=(config, calibration or Calibration.default(), geometry, specs,
                                       self._ctl, child_req, out_w, nice), daemon=True)
        self._req_lock = threading.Lock()
        self._snapshot: dict[str, Any] = {}
        self._events: deque[dict] = deque(maxlen=200)
        self._ticks_at_reset = 0
        self._window = FigureWindow()  # the child's closed seconds of figures: read here, never asked of it
        self.results: deque[RunResult] = deque(maxlen=50)
        self._pump: threading.Thread | None = None
        self._stop = threading.Event()

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> TeleopProcess:
        self._proc.start()
        self._out_w.close()  # the child holds the write end now: its exit is the pipe's end here
        self._pump = threading.Thread(target=self._pump_run, name="control-pump", daemon=True)
        self._pump.start()
        self._call("ping", timeout=timeout)  # the child has built its arm and answers
        return self

    def stop(self) -> None:
        if self._proc.is_alive():
            try:
                self._call("shutdown", timeout=10)
            except TeleopError:
                pass
            self._proc.join(10)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(3)
        if self._pump is not None:
            self._pump.join(5)
        self._stop.set()
        # the child is gone: control messages still queued have no reader, and flushing them into a full
        # pipe would hang this process's exit (multiprocessing joins the queue's feeder thread)
        self._ctl.cancel_join_thread()

    def set_tare(self, tare: Tare | None) -> None:
        """The pedal's tare, for the child's tared newtons (the station's tare collector takes it)."""
        self._ctl.put(("tare", tare))

    # --- requests --------------------------------------------------------------------------------
    def _call(self, method: str, *args: Any, timeout: float = 5.0, **kwargs: Any) -> Any:
        with self._req_lock:
            if not self._proc.is_alive():
                raise TeleopError("the control loop is not running")
            self._req.send((method, args, kwargs))
            if not self._req.poll(timeout):
                raise TeleopError("the control loop did not answer in time")
            ok, value = self._req.recv()
        if ok:
            return value
        kind, message = value
        raise (ValueError if kind == "ValueError" else TeleopError)(message)

    def start_run(self, spec: RunSpec, *, mapping: MappingChoice | None = None) -> dict:
        return self._call("start_run", spec, mapping=mapping, timeout=move_timeout(self.config))

    def stop_run(self, reason: str = "stopped by the experimenter", *, trial_id: int | None = None,
                 detach: bool = False, by: str = "experimenter") -> RunResult | None:
        return self._call("stop_run", reason, trial_id=trial_id, detach=detach, by=by)

    def estop(self, source: str = "experimenter") -> None:
        self._ctl.put(("estop", source))  # the control queue: nothing waits in front of it

    def reset_estop(self, source: str = "experimenter") -> None:
        self._call("reset_estop", source)

    def hold(self, reason: str) -> None:
        self._ctl.put(("hold", reason))

    def reset_arm(self) -> dict:
        return self._call("reset_arm", timeout=move_timeout(self.config))

    def set_interface(self, interface: str) -> None:
        self._call("set_interface", interface)

    def set_mapping(self, signal_fn: Any, *, name: str, zero: Any = None) -> None:
        self._call("set_mapping", signal_fn, name=name, zero=zero)

    def set_button_level(self, level: int) -> None:
        self._call("set_button_level", level)

    def reset_figures(self) -> None:
        self._window.reset()
        self._ticks_at_reset = self._snapshot.get("ticks", 0)

    def figures(self) -> dict[str, Any]:
        """The loop's figures from the seconds it has sent (no request: reading them never holds the tick).

        The top-level keys cover every closed second since the start or `reset_figures`."""
        out = {**self._window.totals(), **self._window.figures()}
        # ticks from the newest snapshot (100 Hz): counted before the first second closes, too
        out["ticks"] = max(out["ticks"], self._snapshot.get("ticks", 0) - self._ticks_at_reset)
        return out

    def snapshot(self) -> dict[str, Any]:
        return self._snapshot

    def events(self) -> list[dict]:
        return list(self._events)

    # --- results (pump thread) -------------------------------------------------------------------
    def _pump_run(self) -> None:
        # reads until the child has ended and everything it sent is handed on (a run's last samples
        # and its result come after the shutdown request)
        try:
            read_messages(self._out_r.fileno(), self._handle)
        finally:
            self._out_r.close()
            self._proc.join(10)
            if self._proc.exitcode not in (0, None):
                log.error("the control process died (exit code %s)", self._proc.exitcode)
            for mirror in self._mirrors.values():
                mirror.set_state({**mirror.status().as_dict(), "connected": False,
                                  "last_error": "the control process has ended"})

    def _handle(self, msg: tuple) -> None:
        try:
            self._dispatch(msg)
        except Exception:
            log.exception("handling a control message failed")

    def _dispatch(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "frames":
            mirror = self._mirrors.get(msg[1])
            if mirror is not None:
                mirror.feed([TimedMessage(_frame(mirror.kind, seq, t_us, data), t_ns) for seq, t_us, data, t_ns in msg[2]])
        elif kind == "link":
            mirror = self._mirrors.get(msg[1])
            if mirror is not None:
                mirror.set_state(msg[2])
        elif kind == "snap":
            self._snapshot = msg[1]
        elif kind == "fig":
            self._window.add(msg[1])
        elif kind == "samples":
            if self._on_sample is not None:
                for row in msg[1]:
                    self._on_sample(row)
        elif kind == "event":
            self._events.append(msg[2])
            if self._on_event is not None:
                self._on_event(msg[1], msg[2])
        elif kind == "finish":
            self.results.append(msg[1])
            if self._on_finish is not None:
                self._on_finish(msg[1])


def _frame_data(kind: int, msg: Any) -> Any:
    """What a frame carries beyond seq and t_us, small for the pipe: counts, a mask, or the board's bytes."""
    if kind == protocol.KIND_PEDAL:
        return cast(protocol.Sample, msg).adc  # a pedal link publishes SAMPLE frames only
    if kind == protocol.KIND_BUTTONS:
        return cast(protocol.Buttons, msg).mask
    b = cast(protocol.Board, msg)
    return (b.pressed, b.leds, b.wire)


def _frame(kind: int, seq: int, t_us: int, data: Any) -> Any:
    """The frame again from `_frame_data`."""
    if kind == protocol.KIND_PEDAL:
        return protocol.Sample(seq, t_us, data)
    if kind == protocol.KIND_BUTTONS:
        return protocol.Buttons(seq, t_us, data)
    return protocol.Board(seq, t_us, *data)


# ------------------------------------------------------------------------------------ the child
def _open_links(specs: dict[str, LinkSpec | None]) -> dict[str, PolledLink | None]:
    return {role: None if spec is None else PolledLink(
        spec.url, kind=spec.kind, baudrate=spec.baudrate, desired_rate_hz=spec.desired_rate_hz, name=spec.name,
        stale_after_s=spec.stale_after_s, retry_s=spec.retry_s) for role, spec in specs.items()}


class _Handover:
    """The child's side of the hand-over: frames, link counters and samples batched into the outbox."""

    def __init__(self, out: Outbox, links: dict[str, PolledLink | None]) -> None:
        self.out = out
        self.links = [link for link in links.values() if link is not None]
        self.frames: dict[str, list[tuple]] = {link.name: [] for link in self.links}
        self.samples: list[dict] = []
        self._status_at = 0.0
        self._flushed_at = self._frames_at = time.monotonic()
        self._status_now = False
        for link in self.links:
            frames = self.frames[link.name]
            def keep(tm: TimedMessage, frames: list[tuple] = frames, kind: int = link.kind) -> None:
                frames.append((tm.msg.seq, tm.msg.t_us, _frame_data(kind, tm.msg), tm.t_ns))

            link.add_listener(keep)
            link.add_state_listener(lambda _up: setattr(self, "_status_now", True))

    def sample(self, row: dict) -> None:
        self.samples.append(row)
        if len(self.samples) >= SAMPLE_BATCH:
            self.flush_samples()

    def flush_samples(self) -> None:
        if self.samples:
            self.out.put(("samples", self.samples))
            self.samples = []

    def tick(self) -> None:
        """Hand over the frames read (every 20 ms) and the links' counters when due; never blocks.

        A link that connected or went is told at once, after the frames read before it."""
        t = time.monotonic()
        changed = self._status_now
        if changed or t - self._frames_at >= FRAMES_EVERY_S:
            self.flush_frames()
            self._frames_at = t
        if changed or t - self._status_at >= STATUS_EVERY_S:
            self.status()
            self._status_at, self._status_now = t, False
        if t - self._flushed_at > 0.05:  # samples at most 50 ms late at any rate
            self.flush_samples()
            self._flushed_at = t
        self.out.flush()

    def event(self, kind: str, event: dict) -> None:
        """An event goes out in order with the frames read before it (a run's start and end say which
        frames the station keeps with its trial)."""
        self.flush_frames()
        self.out.put(("event", kind, event))

    def flush_frames(self) -> None:
        for name, frames in self.frames.items():
            if frames:
                self.out.put(("frames", name, frames.copy()))
                frames.clear()

    def status(self) -> None:
        for link in self.links:
            # no rate_hz: the web process measures it from the device times of the frames it gets
            device = link.device
            self.out.put(("link", link.name, {
                **link._counts(), "connected": link.connected, "reconnects": link._reconnects,
                "last_error": link._last_error, "dropped_by_subscribers": link._sub_drops,
                "device": None if device is None else {f: getattr(device, f) for f in device.__dataclass_fields__}}))


def _child_main(config: TeleopConfig, calibration: Calibration, geometry: PedalGeometry,
                specs: dict[str, LinkSpec | None], ctl: Any, req: Any, out_conn: Any, nice: int | None) -> None:
    """The control process: its ports, a Teleop reading them between ticks, answering requests."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if nice is not None:  # before any thread starts: the control thread inherits it
        priority.set_nice(nice, what="the control process")
    lifeline.watch_parent()  # the station's death ends the loop, however the station dies
    from app.teleop import Teleop

    out = Outbox(os.dup(out_conn.fileno()))
    out_conn.close()
    links = _open_links(specs)
    poller = LinkPoller([link for link in links.values() if link is not None])
    handover = _Handover(out, links)
    tares = TareCollector(calibration, geometry)  # fed the station's tare; it collects none itself
    done = threading.Event()

    def on_finish(result: RunResult) -> None:
        handover.flush_samples()  # the result follows its samples and frames
        handover.flush_frames()
        out.put(("finish", result))

    # STATION_CONTROL_PROFILE=<file>: cProfile of the control thread, written there when the loop stops
    # (a developer's tool: docs/STATION.md "Where the control process's time goes")
    profile_path = os.environ.get("STATION_CONTROL_PROFILE")
    profiler = None
    if profile_path:
        import cProfile

        profiler = cProfile.Profile()

    def pre_tick() -> None:  # on the control thread, first thing in every tick
        if profiler is not None and not getattr(profiler, "_on", False):
            profiler.enable()
            profiler._on = True  # type: ignore[attr-defined]
        _drain_control(ctl, tares, teleop)
        while req.poll():
            method, args, kwargs = req.recv()
            teleop.served_request()
            if not _answer(teleop, req, method, args, kwargs):
                done.set()
        handover.tick()

    teleop = Teleop(pedal=links["pedal"], buttons=links["buttons"], board=links["board"], tared=tares.tared,
                    config=config,
                    on_sample=handover.sample, on_event=handover.event,
                    on_finish=on_finish, on_snapshot=lambda snap: out.put_snapshot(("snap", snap)),
                    pre_tick=pre_tick, on_figures=lambda bucket: out.put(("fig", bucket)),
                    wait_until=poller.wait_until, wait_readable=lambda fd, deadline: poller.wait_until(deadline, fd))
    teleop.start()
    done.wait()  # this thread sleeps: the control thread is the only busy one in this process
    teleop.stop()  # interrupts a run still going; its result is handed over before we leave
    if profiler is not None and profile_path:
        profiler.dump_stats(profile_path)
    for link in links.values():
        if link is not None:
            link.stop()
    handover.flush_frames()
    handover.flush_samples()
    handover.status()
    poller.close()
    out.close()


def _drain_control(ctl: Any, tares: TareCollector, teleop: Any) -> None:
    if ctl.empty():  # one poll of the queue's pipe; `get_nowait` would take its lock every tick first
        return
    while True:
        try:
            msg = ctl.get_nowait()
        except queue.Empty:
            return
        kind = msg[0]
        if kind == "tare":
            tares.use(msg[1])
        elif kind == "estop":
            teleop.estop(msg[1])
        elif kind == "hold":
            teleop.hold(msg[1])


def _answer(teleop: Any, req: Any, method: str, args: tuple, kwargs: dict) -> bool:
    """Perform one request on the loop and send the answer; False when it was the shutdown."""
    if method == "ping":
        req.send((True, "pong"))
        return True
    if method == "shutdown":
        req.send((True, None))
        return False
    allowed = {"start_run", "stop_run", "reset_estop", "reset_arm", "set_interface", "set_mapping",
               "set_button_level", "reset_figures", "figures"}
    try:
        if method not in allowed:
            raise TeleopError(f"unknown request {method!r}")
        req.send((True, getattr(teleop, method)(*args, **kwargs)))
    except ValueError as exc:
        req.send((False, ("ValueError", str(exc))))
    except Exception as exc:
        req.send((False, (type(exc).__name__, str(exc))))
    return True
