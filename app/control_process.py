"""The control loop in a process of its own, so the 1 kHz tick never waits for the web server's GIL.

pybullet holds the GIL during its calls, and a Python thread beside busy threads (uvicorn, the link
readers, the recorder, the viewer feeder) misses most 1 kHz deadlines; in a child process it misses few
(see `tests/benchmarks/bench_sim.py`). So the station keeps its links, recorder and routes, and this
module runs `app.teleop.Teleop` in a spawned child:

- frames: the links' reader threads put each new frame (and each connect/disconnect) on a queue that
  never blocks them; the child's main thread drains it into `LinkView`s that look like `SerialLink` to
  the loop (`latest`, `connected`), with the arrival times stamped by the parent (CLOCK_MONOTONIC is
  shared by the processes);
- requests: `TeleopProcess` has Teleop's public methods; each is sent over a pipe, performed by the child
  on its loop, and answered (errors come back as `TeleopError` / `ValueError`); e-stop goes on the frame
  queue so that no slow request can hold it up;
- results: snapshots (100 Hz), events, finished runs and batched samples come back on one queue and a
  pump thread here hands them to the station's callbacks (the recorder).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from app.control.watchdog import FigureWindow
from app.teleop import MappingChoice, RunResult, RunSpec, TeleopConfig, TeleopError
from hardware import lifeline
from hardware.link import SerialLink, TimedMessage
from hardware.pedal.calibration import Calibration, Tare
from hardware.pedal.geometry import DEFAULT_GEOMETRY, PedalGeometry
from hardware.pedal.tare import TareCollector

log = logging.getLogger(__name__)

SAMPLE_BATCH = 20  # samples per message back to the parent: 50 messages/s at 1 kHz


@dataclass(frozen=True, slots=True)
class _Frame:
    """What the child needs of a frame (small to pickle)."""

    seq: int
    adc: tuple[int, ...] | None = None
    mask: int | None = None


class LinkView:
    """The child's stand-in for a SerialLink: the newest frame and the connection state (a FrameSource)."""

    def __init__(self) -> None:
        self.latest: TimedMessage | None = None
        self.connected = False


class TeleopProcess:
    """The ControlLoop contract (`app/loop.py`), with the loop itself in a child process."""

    def __init__(
        self,
        *,
        pedal: SerialLink | None,
        buttons: SerialLink | None,
        config: TeleopConfig,
        calibration: Calibration | None = None,
        geometry: PedalGeometry = DEFAULT_GEOMETRY,
        on_sample: Callable[[dict], None] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
        on_finish: Callable[[RunResult], None] | None = None,
    ) -> None:
        from app.sim.boards import load_peg_board, load_wire_boards

        self.config = config
        self.pedal, self.buttons = pedal, buttons
        self._on_sample, self._on_event, self._on_finish = on_sample, on_event, on_finish
        self.peg_spec = load_peg_board()
        self.wire_boards = load_wire_boards()
        ctx = mp.get_context("spawn")
        self._frames = ctx.Queue()
        self._out = ctx.Queue()
        self._req, child_req = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, name="control",
                                 args=(config, calibration or Calibration.default(), geometry, pedal is not None,
                                       buttons is not None, self._frames, child_req, self._out), daemon=True)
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
        self._pump = threading.Thread(target=self._pump_run, name="control-pump", daemon=True)
        self._pump.start()
        for name, link in (("pedal", self.pedal), ("buttons", self.buttons)):
            if link is None:
                continue
            link.add_listener(lambda tm, name=name: self._forward(name, tm))
            link.add_state_listener(lambda up, name=name: self._frames.put(("link", name, up)))
            self._frames.put(("link", name, link.connected))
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
        # the child is gone: frames the links still forward have no reader, and flushing them into a full
        # pipe would hang this process's exit (multiprocessing joins the queue's feeder thread)
        self._frames.cancel_join_thread()

    # --- forwarding (reader threads) -------------------------------------------------------------
    def _forward(self, name: str, tm: TimedMessage) -> None:
        m = tm.msg
        frame = _Frame(m.seq, adc=m.adc) if name == "pedal" else _Frame(m.seq, mask=m.mask)
        self._frames.put(("frame", name, frame, tm.t_ns))  # mp.Queue.put never blocks the reader

    def set_tare(self, tare: Tare | None) -> None:
        """The pedal's tare, for the child's tared newtons (it does not see the station's frames' tare)."""
        self._frames.put(("tare", tare))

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
        return self._call("start_run", spec, mapping=mapping)

    def stop_run(self, reason: str = "stopped by the experimenter", *, trial_id: int | None = None,
                 detach: bool = False, by: str = "experimenter") -> RunResult | None:
        return self._call("stop_run", reason, trial_id=trial_id, detach=detach, by=by)

    def estop(self, source: str = "experimenter") -> None:
        self._frames.put(("estop", source))  # the frame queue: nothing waits in front of it

    def reset_estop(self, source: str = "experimenter") -> None:
        self._call("reset_estop", source)

    def hold(self, reason: str) -> None:
        self._frames.put(("hold", reason))

    def reset_arm(self) -> dict:
        return self._call("reset_arm")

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
        # runs until the child has ended and everything it sent is handed on (a run's last samples
        # and its result come after the shutdown request)
        while True:
            try:
                msg = self._out.get(timeout=0.2)
            except queue.Empty:
                if not self._proc.is_alive():
                    if self._proc.exitcode not in (0, None):
                        log.error("the control process died (exit code %s)", self._proc.exitcode)
                    return
                if self._stop.is_set():
                    return
                continue
            try:
                self._dispatch(msg)
            except Exception:
                log.exception("handling a control message failed")

    def _dispatch(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "snap":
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


# ------------------------------------------------------------------------------------ the child
def _child_main(config: TeleopConfig, calibration: Calibration, geometry: PedalGeometry, has_pedal: bool,
                has_buttons: bool, frames: Any, req: Any, out: Any) -> None:
    """The control process: a Teleop fed from the frame queue, answering requests from the pipe."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    lifeline.watch_parent()  # the station's death ends the loop, however the station dies
    from app.teleop import Teleop

    links = {"pedal": LinkView() if has_pedal else None, "buttons": LinkView() if has_buttons else None}
    tares = TareCollector(calibration, geometry)  # fed the station's tare; it collects none itself
    pending: list[dict] = []
    lock = threading.Lock()

    def on_sample(row: dict) -> None:
        with lock:
            pending.append(row)
            if len(pending) >= SAMPLE_BATCH:
                out.put(("samples", pending.copy()))
                pending.clear()

    def flush_samples() -> None:
        with lock:
            if pending:
                out.put(("samples", pending.copy()))
                pending.clear()

    def on_finish(result: RunResult) -> None:
        flush_samples()  # the result follows its samples
        out.put(("finish", result))

    done = threading.Event()

    def pre_tick() -> None:  # on the control thread, first thing in every tick
        _drain_frames(frames, links, tares, teleop)
        while req.poll():
            method, args, kwargs = req.recv()
            teleop.served_request()
            if not _answer(teleop, req, method, args, kwargs):
                done.set()
        if time.monotonic() - flushed[0] > 0.05:  # samples at most 50 ms late at any rate
            flush_samples()
            flushed[0] = time.monotonic()

    flushed = [time.monotonic()]
    teleop = Teleop(pedal=links["pedal"], buttons=links["buttons"], tared=tares.tared, config=config,
                    on_sample=on_sample, on_event=lambda k, ev: out.put(("event", k, ev)), on_finish=on_finish,
                    on_snapshot=lambda snap: out.put(("snap", snap)), pre_tick=pre_tick,
                    on_figures=lambda bucket: out.put(("fig", bucket)))
    teleop.start()
    done.wait()  # this thread sleeps: the control thread is the only busy one in this process
    teleop.stop()  # interrupts a run still going; its result is flushed before we leave
    flush_samples()
    out.close()
    out.join_thread()


def _drain_frames(frames: Any, links: dict[str, LinkView | None], tares: TareCollector, teleop: Any) -> None:
    while True:
        try:
            msg = frames.get_nowait()
        except queue.Empty:
            return
        kind = msg[0]
        if kind == "frame":
            _, name, frame, t_ns = msg
            view = links.get(name)
            if view is not None:
                view.latest = TimedMessage(frame, t_ns)  # type: ignore[arg-type]
        elif kind == "link":
            view = links.get(msg[1])
            if view is not None:
                view.connected = bool(msg[2])
        elif kind == "tare":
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
