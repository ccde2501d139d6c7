"""Serial links without threads of their own, for a process whose one thread also runs the control tick.

`SerialLink` gives each port a reader thread; in the control process that thread would compete with the
tick for the GIL, and forwarding its frames through the web process cost the loop a hop (frame → arm p99
22.7 ms under load). So the control process opens its ports as `PolledLink`s and waits on their file
descriptors until the next deadline (`LinkPoller.wait_until`): a frame is read and stamped the moment
it arrives, the tick runs on time, and nothing else in the process is busy. A loop clocked by the arm
waits on the arm's socket instead and reads what the ports hold at each controller message (`drain`),
stamping each frame back from that moment by its device time. The framing, counters, INFO handshake,
stale rule and reconnects are `SerialLink`'s own (the same methods), only driven by readiness or by the
tick instead of a blocking read.

`LinkMirror` is the other end: what the web process holds in place of a link it no longer opens. It is
fed the child's frames and counters and answers `latest`, `status()`, `subscribe()` and listeners as
`SerialLink` does, so the routes, the tare and the capture recorder do not know the difference.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import selectors
import threading
import time
from collections.abc import Iterable
from typing import Any

import serial

from hardware import protocol
from hardware.link import LinkStatus, SerialLink, TimedMessage

log = logging.getLogger(__name__)

INFO_ASK_S = 0.5  # as SerialLink: ask for INFO again this often until it comes


class PolledLink(SerialLink):
    """A SerialLink read by whoever calls `service` and `on_readable` (a `LinkPoller`): no thread.

    Reads and writes never block (timeouts 0): a full pty drops a request, and the next one goes out
    half a second later, as the threaded link's retry would."""

    def __init__(self, url: str, **kwargs: Any) -> None:
        super().__init__(url, **kwargs)
        self.read_timeout_s = 0.0
        self.write_timeout_s = 0.0
        self._opened = 0.0
        self._asked = 0.0
        self._retry_at = 0.0  # when to try to open the port next (monotonic s)
        self._first = True
        self._data_type = protocol.DATA_TYPE_OF_KIND[self.kind]
        self._own: threading.Thread | None = None  # `start()` alone (tests, tools): a poller of its own

    # --- driven by a poller ----------------------------------------------------------------------
    def fileno(self) -> int | None:
        """The open port's descriptor to wait on; None when closed (or a URL without one)."""
        ser = self._ser
        if ser is None:
            return None
        try:
            return ser.fileno()
        except (AttributeError, OSError, serial.SerialException):
            return None

    def service(self, now_s: float) -> float:
        """Open the port when due, ask for INFO or give up on it; returns when to be serviced next."""
        if self._stop.is_set():
            return now_s + 1.0
        if self._ser is None:
            if now_s < self._retry_at:
                return self._retry_at
            if not self._open():
                self._retry_at = now_s + self.retry_s
                return self._retry_at
            if not self._first:
                self._reconnects += 1
            self._first = False
            self.send(protocol.RequestInfo())
            self._opened = self._asked = now_s
        if self.device is None and self._ser is not None:
            try:
                self._asked = self._ask_info(self._opened, self._asked, now_s)
            except serial.SerialException as exc:
                self._fail(exc)
                return self._retry_at
            return self._asked + INFO_ASK_S
        return now_s + 1.0

    def on_readable(self, now_ns: int) -> None:
        """The port has bytes (or has gone): read what is there, decode, publish."""
        ser, dec = self._ser, self._decoder
        if ser is None or dec is None:
            return
        try:
            chunk = ser.read(max(1, ser.in_waiting))
            if chunk:
                self._accept(dec, chunk, now_ns, self._data_type)
        except (serial.SerialException, OSError) as exc:
            self._fail(exc)
        except Exception as exc:  # a bug must not end the control process's reading silently
            log.exception("%s link reader failed", self.name)
            self._fail(exc, prefix="reader error: ")

    def drain(self) -> None:
        """Read everything the port holds now, without waiting: a loop clocked by the arm reads its ports
        once per controller message instead of waking for each frame. The frames are back-dated from
        the moment of the read by their device times (`SerialLink._accept`)."""
        ser, dec = self._ser, self._decoder
        if ser is None or dec is None:
            return
        fd = self.fileno()
        try:
            if fd is None:  # a pyserial URL without a descriptor
                chunk = ser.read(ser.in_waiting) if ser.in_waiting else b""
            else:
                chunk = _read_available(fd)
            if chunk:
                self._accept(dec, chunk, time.monotonic_ns(), self._data_type, backdate=True)
        except (serial.SerialException, OSError) as exc:
            self._fail(exc)
        except Exception as exc:  # a bug must not end the control process's reading silently
            log.exception("%s link reader failed", self.name)
            self._fail(exc, prefix="reader error: ")

    def _fail(self, exc: BaseException, *, prefix: str = "") -> None:
        self._last_error = f"{prefix}{exc}"
        self._close(str(exc))
        self._retry_at = time.monotonic() + self.retry_s

    # --- alone (a thread that only polls this link) ----------------------------------------------
    def start(self) -> PolledLink:
        if self._own is None:
            self._stop.clear()
            self._own = threading.Thread(target=self._poll_alone, name=f"poll-{self.name}", daemon=True)
            self._own.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._own is not None:
            self._own.join(timeout)
            self._own = None
        self._close("stopped")

    def _poll_alone(self) -> None:
        poller = LinkPoller([self])
        try:
            while not self._stop.is_set():
                poller.wait_until(time.monotonic_ns() + 20_000_000)
        finally:
            poller.close()


class LinkPoller:
    """Waits on several `PolledLink`s at once until a deadline, reading each frame as it arrives."""

    def __init__(self, links: Iterable[PolledLink]) -> None:
        self.links = [link for link in links if link is not None]
        self._sel = selectors.DefaultSelector()
        self._fds: dict[int, tuple[Any, int]] = {}  # id(link) -> (its port object, descriptor) registered
        self._next_service = 0.0
        self._clock_sel = selectors.DefaultSelector()  # the descriptors whose readiness ends a clocked wait
        self._wake: set[int] = set()

    def _sync(self, now_s: float) -> None:
        nxt = now_s + 1.0
        for link in self.links:
            nxt = min(nxt, link.service(now_s))
            ser, had = link._ser, self._fds.get(id(link))
            if had is not None and had[0] is ser:
                continue
            if had is not None:  # closed (epoll forgot it already): the number may come back for a new port
                with contextlib.suppress(KeyError, ValueError, OSError):
                    self._sel.unregister(had[1])
                del self._fds[id(link)]
            fd = link.fileno()
            if fd is not None:
                self._sel.register(fd, selectors.EVENT_READ, link)
                self._fds[id(link)] = (ser, fd)
        self._next_service = nxt

    def _changed(self) -> bool:
        for link in self.links:
            had = self._fds.get(id(link))
            if (had[0] if had is not None else None) is not link._ser:
                return True
        return False

    def wait_until(self, deadline_ns: int, wake_fd: int | None = None) -> bool:
        """Read every frame that arrives before `deadline_ns` (monotonic), then return False.

        With `wake_fd` (the arm's EGM socket, whose messages clock the loop) the ports do not wake this
        process: it waits on `wake_fd` alone and returns True as soon as that is readable (False at the
        deadline), having read everything the ports hold by then (`PolledLink.drain`). At 250 messages
        a second that is a quarter of the wake-ups a 1 kHz pedal would cost, and the tick still maps the
        freshest frame: the newest one read is at most one pedal period old."""
        if wake_fd is not None:
            return self._wait_clocked(deadline_ns, wake_fd)
        while (timeout := self._timeout(deadline_ns)) is not None:
            if not self._fds:
                time.sleep(timeout)
                continue
            for key, _ in self._sel.select(timeout):
                key.data.on_readable(time.monotonic_ns())
        return False

    def _timeout(self, deadline_ns: int) -> float | None:
        """Service the links when due; how long the next wait may be (None: the deadline has passed)."""
        now_s = time.monotonic()
        if now_s >= self._next_service or self._changed():
            self._sync(now_s)
        timeout_ns = deadline_ns - time.monotonic_ns()
        if timeout_ns <= 0:
            return None
        return min(timeout_ns / 1e9, max(self._next_service - now_s, 0.0))

    def _wait_clocked(self, deadline_ns: int, wake_fd: int) -> bool:
        if wake_fd not in self._wake:
            self._clock_sel.register(wake_fd, selectors.EVENT_READ)
            self._wake.add(wake_fd)
        woken = False
        while (timeout := self._timeout(deadline_ns)) is not None:
            if self._clock_sel.select(timeout):
                woken = True
                break
        for link in self.links:
            link.drain()
        return woken

    def close(self) -> None:
        self._sel.close()
        self._clock_sel.close()


def _read_available(fd: int) -> bytes:
    """Whatever a serial descriptor holds now (b"" when nothing); a port that has gone raises.

    A port with VMIN 0 reads b"" both when it is empty and when it has gone, so readiness decides (as
    in pyserial: readable and empty is a device that has gone)."""
    if not select.select([fd], [], [], 0)[0]:
        return b""
    chunks: list[bytes] = []
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except BlockingIOError:
            break
        if not chunk:
            if chunks:
                break
            raise serial.SerialException("device reports readiness to read but returned no data "
                                         "(device disconnected or multiple access on port?)")
        chunks.append(chunk)
        if len(chunk) < 1 << 16:
            break
    return b"".join(chunks)


class LinkMirror(SerialLink):
    """A link opened by another process, as this one sees it: fed frames and counters, never a port."""

    def __init__(self, url: str, **kwargs: Any) -> None:
        super().__init__(url, **kwargs)
        self._status: dict[str, Any] = {}

    def start(self) -> LinkMirror:
        return self

    def stop(self, timeout: float = 2.0) -> None:
        return None

    def send(self, msg: protocol.Message) -> bool:
        return False  # the port is the other process's

    def feed(self, frames: Iterable[TimedMessage]) -> None:
        for tm in frames:
            self._publish(tm)

    def set_state(self, status: dict[str, Any]) -> None:
        """The other process's counters and connection state (LinkStatus fields)."""
        self._status = status
        device = status.get("device")
        self.device = protocol.Info(**device) if device else None
        if bool(status.get("connected")) != self._connected:
            self._connected = bool(status.get("connected"))
            self._state_changed(self._connected)

    def status(self) -> LinkStatus:
        s = self._status
        return LinkStatus(
            name=self.name, port=self.url, connected=self._connected, stale=not self.is_fresh(),
            device=s.get("device") if self._connected else None, frames=s.get("frames", 0),
            lost=s.get("lost", 0), crc_errors=s.get("crc_errors", 0), decode_errors=s.get("decode_errors", 0),
            unknown_types=s.get("unknown_types", 0), rate_hz=round(self.rate_hz(), 1),
            reconnects=s.get("reconnects", 0), last_error=s.get("last_error"),
            dropped_by_subscribers=self._sub_drops + s.get("dropped_by_subscribers", 0),
        )
