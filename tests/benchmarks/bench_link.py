"""1 kHz end to end: the virtual pedal process writes a frame -> a link subscriber receives it.

Latency per frame = arrival (`time.monotonic_ns()` on the reader thread) − the device's send time
(its boot instant + t_us; CLOCK_MONOTONIC is shared by the two processes). The plain alternative in the
same run is a bare pyserial read loop on the same pty with no decoder, thread or queue, so the ratio shows
what the station's link adds on top of the kernel and the pty.
"""

from __future__ import annotations

import time

import numpy as np
import serial

from hardware import protocol
from hardware.link import SerialLink
from hardware.virtual.launcher import VirtualProcess

DURATION_S = 10.0


def _latencies_link(vp: VirtualProcess) -> tuple[np.ndarray, dict]:
    boot = vp.command(action="status")["t_boot_monotonic"]
    with SerialLink(vp.url, kind=protocol.KIND_PEDAL) as link:
        t0 = time.monotonic()
        while not link.connected and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        boot = vp.command(action="status")["t_boot_monotonic"]
        q = link.subscribe(maxsize=100_000)
        time.sleep(DURATION_S)
        link.unsubscribe(q)
        st = link.status()
    lat = []
    while not q.empty():
        tm = q.get_nowait()
        lat.append(tm.t_ns / 1e9 - (boot + tm.msg.t_us / 1e6))
    return np.asarray(lat) * 1e3, st.as_dict()


def _latencies_bare(vp: VirtualProcess) -> np.ndarray:
    boot = vp.command(action="status")["t_boot_monotonic"]
    ser = serial.serial_for_url(vp.url, timeout=0.05)
    buf = b""
    lat = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < DURATION_S:
            chunk = ser.read(max(1, ser.in_waiting))
            now = time.monotonic()
            buf += chunk
            *frames, buf = buf.split(b"\x00")
            for f in frames:
                if len(f) == 28:  # a SAMPLE frame: COBS adds one byte to the 27-byte body+crc
                    try:
                        body = protocol.cobs_decode(f)
                    except protocol.ProtocolError:
                        continue
                    t_us = int.from_bytes(body[5:9], "little")
                    lat.append(now - (boot + t_us / 1e6))
    finally:
        ser.close()
    return np.asarray(lat) * 1e3


def main() -> None:
    with VirtualProcess("pedal", rate_hz=1000) as vp:
        link_ms, st = _latencies_link(vp)
        # a replug restarts the device clock; re-read it in the bare loop
        vp.command(action="unplug")
        vp.command(action="replug")
        bare_ms = _latencies_bare(vp)
    p = lambda a, q: float(np.percentile(a, q)) if len(a) else float("nan")  # noqa: E731
    print(f"1 kHz pedal, {DURATION_S:.0f} s: {len(link_ms)} frames via SerialLink, lost {st['lost']}, "
          f"crc {st['crc_errors']}, measured {st['rate_hz']} Hz")
    print(f"  device write -> subscriber   p50 {p(link_ms, 50):.3f} ms  p99 {p(link_ms, 99):.3f} ms  "
          f"max {link_ms.max():.3f} ms")
    print(f"  device write -> bare read    p50 {p(bare_ms, 50):.3f} ms  p99 {p(bare_ms, 99):.3f} ms "
          f"({len(bare_ms)} frames)")
    print(f"  ratio link/bare: p50 {p(link_ms, 50) / p(bare_ms, 50):.2f}x  p99 {p(link_ms, 99) / p(bare_ms, 99):.2f}x")


if __name__ == "__main__":
    main()
