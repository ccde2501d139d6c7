"""The serial link to a device: a reader thread that turns bytes into timestamped frames.

Transport apart from framing (pyserial's ReaderThread + Packetizer): this thread only moves bytes from
the port into `hardware.protocol.FrameDecoder` and hands each decoded frame, stamped with
`time.monotonic_ns()` on arrival, to the latest-sample slot and to subscriber queues. Opening a real
Mega resets it (DTR), so samples are trusted only after its INFO has arrived; INFO is requested after
open and again until it comes. Unplug or any SerialException closes the port, reports `connected: false`
and retries every `retry_s`. Every read and write has a timeout, so nothing can hang.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Protocol

import serial

from hardware import protocol

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class TimedMessage:
    """A decoded frame and when it arrived at the host (monotonic ns)."""

    msg: protocol.DataMessage
    t_ns: int


class FrameSource(Protocol):
    """What a control loop reads of a link: the newest frame and whether the link is up.

    `SerialLink` provides it, and so does any stand-in that is handed frames some other way (the control
    process's `LinkView`); it lives here, beside the frames it hands out, so the loop and its contract
    both take it from the link and not from each other.
    """

    @property
    def latest(self) -> TimedMessage | None: ...

    @property
    def connected(self) -> bool: ...


@dataclass
class LinkStatus:
    """What `/api/health` shows of one link."""

    name: str
    port: str
    connected: bool
    stale: bool
    device: dict | None
    frames: int
    lost: int
    crc_errors: int
    decode_errors: int
    unknown_types: int
    rate_hz: float
    reconnects: int
    last_error: str | None
    dropped_by_subscribers: int

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Counters:
    # counts of the connections before this one's decoder was created, so counters survive reconnects
    base: dict[str, int] = field(default_factory=dict)


class SerialLink:
    """Owns one serial port: open, read, decode, publish, reconnect. Thread-safe readers."""

    def __init__(
        self,
        url: str,
        *,
        kind: int,
        baudrate: int = 500_000,
        stale_after_s: float = 0.1,
        retry_s: float = 0.5,
        info_timeout_s: float = 3.0,
        desired_rate_hz: int | None = None,
        name: str = "pedal",
        read_timeout_s: float = 0.02,
    ) -> None:
        if kind not in protocol.DATA_TYPE_OF_KIND:
            raise ValueError(f"kind must be one of {sorted(protocol.DATA_TYPE_OF_KIND)} (SPEC §5 INFO kinds), got {kind!r}")
        self.url = url
        self.kind = kind
        self.baudrate = baudrate
        self.stale_after_ns = int(stale_after_s * 1e9)
        self.retry_s = retry_s
        self.info_timeout_s = info_timeout_s
        self.desired_rate_hz = desired_rate_hz
        self.name = name
        self.read_timeout_s = read_timeout_s
        self.write_timeout_s = 0.2
        self.latest: TimedMessage | None = None
        self.device: protocol.Info | None = None
        self._lock = threading.Lock()
        self._subs: tuple[queue.Queue[TimedMessage], ...] = ()  # replaced whole: the reader never locks
        self._sub_drops = 0
        self._ser: serial.Serial | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._connected = False
        self._totals = _Counters()
        self._decoder: protocol.FrameDecoder | None = None
        self._reconnects = 0
        self._last_error: str | None = None
        self._device_times: deque[int] = deque(maxlen=4096)  # t_us of the last data frames, for rate_hz
        self._listeners: list[Callable[[TimedMessage], object]] = []
        self._listener_errors = 0
        self._state_listeners: list[Callable[[bool], object]] = []

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> SerialLink:
        if self._thread is not None:
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"link-{self.name}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close("stopped")

    def __enter__(self) -> SerialLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- consumers -------------------------------------------------------------------------------
    def subscribe(self, maxsize: int = 10_000) -> queue.Queue[TimedMessage]:
        """A queue receiving every frame of the device kind (and INFO); full queues drop, never block."""
        q: queue.Queue[TimedMessage] = queue.Queue(maxsize)
        with self._lock:
            self._subs = (*self._subs, q)
        return q

    def unsubscribe(self, q: queue.Queue[TimedMessage]) -> None:
        with self._lock:
            self._subs = tuple(x for x in self._subs if x is not q)

    def add_state_listener(self, fn: Callable[[bool], object]) -> None:
        """Call `fn(connected: bool)` on the reader thread whenever the link connects or closes."""
        self._state_listeners.append(fn)

    def _state_changed(self, connected: bool) -> None:
        for fn in self._state_listeners:
            try:
                fn(connected)
            except Exception:
                log.exception("%s link state listener failed", self.name)

    def add_listener(self, fn: Callable[[TimedMessage], object]) -> None:
        """Call `fn(TimedMessage)` on the reader thread for each data frame; keep it quick."""
        self._listeners.append(fn)

    @property
    def connected(self) -> bool:
        return self._connected

    def is_fresh(self, now_ns: int | None = None) -> bool:
        """True when connected and the latest data frame is younger than `stale_after_s`."""
        latest = self.latest
        if not self._connected or latest is None:
            return False
        now = time.monotonic_ns() if now_ns is None else now_ns
        return now - latest.t_ns <= self.stale_after_ns

    def status(self) -> LinkStatus:
        c = self._counts()
        return LinkStatus(
            name=self.name, port=self.url, connected=self._connected, stale=not self.is_fresh(),
            device=asdict(self.device) if self.device is not None and self._connected else None,
            frames=c["frames"], lost=c["lost"], crc_errors=c["crc_errors"],
            decode_errors=c["decode_errors"], unknown_types=c["unknown_types"],
            rate_hz=round(self.rate_hz(), 1), reconnects=self._reconnects, last_error=self._last_error,
            dropped_by_subscribers=self._sub_drops,
        )

    def rate_hz(self, window_s: float = 1.0) -> float:
        """Data frames received per second of the device's clock, over the last `window_s` of it (or
        since INFO when the link is younger); 0 when disconnected or silent for the whole window.

        By the frames' own `t_us`, not their arrival: a host that is late to read (or a process that
        forwards frames in batches) still shows the rate the device sends and the link receives, while
        a lost frame lowers it."""
        latest = self.latest
        if not self._connected or latest is None or time.monotonic_ns() - latest.t_ns > window_s * 1e9:
            return 0.0
        stamps = list(self._device_times)
        if len(stamps) < 2:
            return 0.0
        newest, window_us = stamps[-1], window_s * 1e6
        n, span = 1, 0
        for t in reversed(stamps[:-1]):
            age = (newest - t) & 0xFFFFFFFF  # t_us wraps at 2^32 us (71 min)
            if age > window_us:
                break
            n, span = n + 1, age
        if span <= 50_000:
            return 0.0
        return (n - 1) * 1e6 / span

    def send(self, msg: protocol.Message) -> bool:
        ser = self._ser
        if ser is None:
            return False
        try:
            ser.write(protocol.encode_frame(msg))
            return True
        except (serial.SerialException, OSError) as exc:
            self._last_error = f"write failed: {exc}"
            return False

    # --- reader thread ---------------------------------------------------------------------------
    def _counts(self) -> dict[str, int]:
        base = self._totals.base
        d = self._decoder
        s = d.stats if d is not None else None
        return {
            "frames": base.get("frames", 0) + (s.frames if s else 0),
            "lost": base.get("lost", 0) + (s.lost if s else 0),
            "crc_errors": base.get("crc_errors", 0) + (s.crc_errors if s else 0),
            "decode_errors": base.get("decode_errors", 0) + (s.decode_errors if s else 0),
            "unknown_types": base.get("unknown_types", 0) + (s.unknown_types if s else 0),
        }

    def _open(self) -> bool:
        try:
            ser = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=self.read_timeout_s,
                                        write_timeout=self.write_timeout_s, do_not_open=True)
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            self._last_error = f"open {self.url}: {exc}"
            return False
        with contextlib.suppress(Exception):
            ser.reset_input_buffer()
        self._totals.base = self._counts()
        # the device may be streaming already: the first bytes can be the tail of a frame sent before
        self._decoder = protocol.FrameDecoder(joining=True)
        self._ser = ser
        self.device = None
        return True

    def _close(self, reason: str) -> None:
        was = self._connected
        self._connected = False
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()
        if was:
            self._state_changed(False)
            level = logging.INFO if reason == "stopped" else logging.WARNING
            log.log(level, "%s link to %s closed: %s", self.name, self.url, reason)

    def _run(self) -> None:
        first = True
        while not self._stop.is_set():
            if not self._open():
                self._stop.wait(self.retry_s)
                continue
            if not first:
                self._reconnects += 1
            first = False
            try:
                self._session()
            except (serial.SerialException, OSError) as exc:
                self._last_error = str(exc)
                self._close(str(exc))
            except Exception as exc:  # a bug must not kill the thread silently
                log.exception("%s link reader failed", self.name)
                self._last_error = f"reader error: {exc}"
                self._close(str(exc))
            else:
                self._close("stopped")
            if not self._stop.is_set():
                self._stop.wait(self.retry_s)

    def _session(self) -> None:
        ser = self._ser
        dec = self._decoder
        assert ser is not None and dec is not None
        self.send(protocol.RequestInfo())
        asked = time.monotonic()
        opened = asked
        data_type = protocol.DATA_TYPE_OF_KIND[self.kind]
        while not self._stop.is_set():
            chunk = ser.read(max(1, ser.in_waiting))
            now = time.monotonic_ns()
            if not chunk:
                if self.device is None:
                    asked = self._ask_info(opened, asked, time.monotonic())
                continue
            self._accept(dec, chunk, now, data_type)

    def _accept(
        self, dec: protocol.FrameDecoder, chunk: bytes, now: int,
        data_type: type[protocol.Sample] | type[protocol.Buttons] | type[protocol.Board],
        *, backdate: bool = False,
    ) -> None:
        """Decode a chunk that arrived at `now` and publish its data frames.

        `backdate`: the chunk was read at `now` but its frames arrived over the time since the last read
        (a reader that drains the port once per control tick): the newest frame is stamped `now` and
        each one before it earlier by the device time between them, never before the frame published
        before it."""
        frames: list[protocol.Sample | protocol.Buttons | protocol.Board] = []
        for msg in dec.feed(chunk):
            if isinstance(msg, protocol.Info):
                self._on_info(msg)
                continue
            if self.device is None or not isinstance(msg, data_type):
                continue  # samples before INFO are not trusted (the Mega may still be booting)
            if backdate:
                frames.append(msg)
            else:
                self._publish(TimedMessage(msg, now))
        if frames:
            newest = frames[-1].t_us
            floor = self.latest.t_ns if self.latest is not None else 0
            for msg in frames:
                floor = max(now - ((newest - msg.t_us) & 0xFFFFFFFF) * 1000, floor)  # t_us wraps at 2^32
                self._publish(TimedMessage(msg, floor))

    def _publish(self, tm: TimedMessage) -> None:
        """The frame is the newest; listeners and subscribers get it (a full subscriber drops it)."""
        self.latest = tm
        self._device_times.append(tm.msg.t_us)
        for fn in self._listeners:
            try:
                fn(tm)
            except Exception:  # a consumer's bug must not disconnect the device
                self._listener_errors += 1
                if self._listener_errors == 1:
                    log.exception("%s link listener failed (logged once)", self.name)
        for q in self._subs:
            try:
                q.put_nowait(tm)
            except queue.Full:
                self._sub_drops += 1

    def _ask_info(self, opened: float, asked: float, t: float) -> float:
        """No INFO yet: ask again every 0.5 s, give up after `info_timeout_s`; returns when last asked."""
        if t - opened > self.info_timeout_s:
            raise serial.SerialException(f"no INFO from {self.url} within {self.info_timeout_s} s")
        if t - asked > 0.5:
            self.send(protocol.RequestInfo())
            return t
        return asked

    def _on_info(self, info: protocol.Info) -> None:
        if info.kind != self.kind:
            raise serial.SerialException(
                f"{self.url} is a kind-{info.kind} device ({info.firmware}), expected kind {self.kind}")
        if info.protocol != protocol.PROTOCOL_VERSION:
            raise serial.SerialException(f"{self.url} speaks protocol {info.protocol}, expected "
                                         f"{protocol.PROTOCOL_VERSION}")
        first = self.device is None
        self.device = info
        if first and self._decoder is not None:
            self._decoder.reset_sequences()  # a (re)booted device restarts seq at 0
        if first and self.desired_rate_hz and info.rate_hz != self.desired_rate_hz:
            self.send(protocol.SetRate(self.desired_rate_hz))
        if first:
            self._connected = True
            self._state_changed(True)
            self._last_error = None
            log.info("%s connected on %s: %s at %d Hz", self.name, self.url, info.firmware, info.rate_hz)
