"""A `PolledLink` read the way the control process reads it when the arm clocks the loop."""

from __future__ import annotations

import socket
import threading
import time

from hardware.polled import LinkPoller, PolledLink

CYCLE_S = 0.004  # an IRC5's EGM cycle


class ClockedLink(PolledLink):
    """Drained at each message of a 4 ms ticker (the controller's stand-in), never woken by its port.

    `drains` counts the waits that a message ended."""

    def __init__(self, url: str, **kwargs) -> None:
        super().__init__(url, **kwargs)
        self.drains = 0

    def _poll_alone(self) -> None:
        recv, send = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        recv.setblocking(False)

        def ticker() -> None:
            due = time.monotonic()
            while not self._stop.is_set():
                due += CYCLE_S
                time.sleep(max(due - time.monotonic(), 0.0))
                send.send(b"m")

        beat = threading.Thread(target=ticker, name=f"tick-{self.name}", daemon=True)
        beat.start()
        poller = LinkPoller([self])
        try:
            while not self._stop.is_set():
                if poller.wait_until(time.monotonic_ns() + 10_000_000, recv.fileno()):
                    self.drains += 1
                    while True:
                        try:
                            recv.recv(16)
                        except BlockingIOError:
                            break
        finally:
            beat.join(1)
            poller.close()
            recv.close()
            send.close()
