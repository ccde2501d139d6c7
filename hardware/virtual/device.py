"""The virtual device process: a pty that behaves like the Arduino Mega running the firmware.

It sends INFO at boot, answers REQUEST_INFO and SET_RATE, and paces its frames by absolute time (frame n
leaves at t0 + n / rate, so there is no drift; when the process falls behind it catches up with a short
burst, as the Mega's buffered ADC scan would). A local control socket (a UNIX datagram socket carrying
JSON) lets the station or a test push the virtual foot, press buttons, unplug and replug the device, and
inject corruption; SIGUSR1 unplugs and SIGUSR2 replugs too.

Writes to the pty are non-blocking: when nobody reads, the kernel buffer fills and frames are dropped
while seq keeps counting, exactly the gap a host would see from a real device.

A frame costs what it needs: between frames the loop waits in one `select` on the control socket and the
pty, so a command or a host request wakes it at once and an idle wait makes no other system call; the
pedal's counts come from the equilibrium cached for the wrench and noise drawn a block of frames at a
time (`_CountStream`), and its SAMPLE is packed by `protocol.encode_sample_frame`. For a held push the
frames are the ones the plain per-frame path (`_VirtualFoot.counts` then `protocol.encode_frame`) makes,
byte for byte for the same seed; a script is solved at points along it and interpolated between them
(`_VirtualFoot.track_counts`), within half a count of a solve every frame. Before, a moving push cost a
solve (about 1 ms here) every frame and the pedal fell below its rate during the A3.3 ramps.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import os
import select
import signal
import socket
import struct
import sys
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from hardware import lifeline, protocol
from hardware.virtual.board import BoardState
from hardware.virtual.script import DIRECTION_WRENCH, Track

if TYPE_CHECKING:
    import argparse

    from hardware.pedal.statics import Equilibrium

log = logging.getLogger(__name__)

DeviceKind = Literal["pedal", "buttons", "board"]
FIRMWARE = {"pedal": "vpedal-1.0", "buttons": "vbuttons-1.0", "board": "vboard-1.0"}
_INFO_KIND = {"pedal": (protocol.KIND_PEDAL, 8), "buttons": (protocol.KIND_BUTTONS, 6),
              "board": (protocol.KIND_BOARD, protocol.BOARD_PEGS)}  # INFO kind and channels
MAX_CATCH_UP_FRAMES = 200  # after a long stall, skip ahead instead of flooding the link
NOISE_BLOCK_FRAMES = 1024  # the pedal's ADC noise is drawn for this many frames in one call
COUNTS_CHUNK_FRAMES = 64  # while the wrench holds, counts are rounded for this many frames at once
TRACK_STEP = np.array([0.15, 0.15, 0.015, 0.015])  # N, N, N·m, N·m between the solved points of a track
KNOT_CACHE = 20_000  # solved track points kept (8 floats each)


@dataclass
class Injection:
    """Corruption to apply to the next `count` frames (for counter tests against a live device)."""

    kind: Literal["crc", "drop", "garbage", "unknown", "truncate"]
    count: int


@dataclass
class DeviceState:
    kind: DeviceKind
    rate_hz: int
    seq: int = 0
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(4))
    mask: int = 0
    track: Track | None = None
    track_t0: float = 0.0
    plugged: bool = True
    injections: list[Injection] = field(default_factory=list)
    frames_sent: int = 0
    frames_dropped: int = 0
    board: BoardState = field(default_factory=BoardState)


class VirtualDevice:
    """One virtual pedal or button box behind a pty. Run with `run()`; stop with SIGTERM."""

    def __init__(
        self,
        kind: DeviceKind,
        *,
        rate_hz: int,
        link: Path | None = None,
        control: Path | None = None,
        track: Track | None = None,
        noise_counts: float = 1.5,
        seed: int = 0,
        calibration_file: Path | None = None,
    ) -> None:
        self.state = DeviceState(kind=kind, rate_hz=rate_hz, track=track)
        self.link = link
        self.control_path = control
        self.noise_counts = noise_counts
        self.rng = np.random.default_rng(seed)
        self.master: int | None = None
        self.port: str | None = None
        self.ctl: socket.socket | None = None
        self._rx = protocol.FrameDecoder()
        self._running = True
        self._t_boot = time.monotonic()
        self._foot = _VirtualFoot(calibration_file) if kind == "pedal" else None
        self._counts = _CountStream() if self._foot is not None else None
        self._host_attached = False  # a host holds the pty's slave open (else the master reads EIO)
        self._retime = False
        self._last_frame = b""
        self._plug_request: str | None = None
        self._unsent = b""  # the tail of a frame the pty buffer had no room for

    # --- pty -------------------------------------------------------------------------------------
    def plug(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.port = os.ttyname(slave)
        os.close(slave)  # the host opens it by name; with no reader, writes are discarded by the kernel
        self.master = master
        self._unsent = b""
        self._host_attached = False  # nobody has opened the new pty yet
        self.state.plugged = True
        self._point_link()
        self.state.seq = 0  # a replugged Mega reboots: seq restarts and INFO goes out first
        self._t_boot = time.monotonic()
        self._write(protocol.encode_frame(self._info()))
        return self.port

    def _point_link(self) -> None:
        """Point the stable link (like /dev/serial/by-id) at the current pty, atomically."""
        if self.link is None or self.port is None:
            return
        tmp = self.link.with_name(self.link.name + ".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(self.port)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
        self.state.plugged = False

    def _info(self) -> protocol.Info:
        kind, channels = _INFO_KIND[self.state.kind]
        return protocol.Info(protocol=protocol.PROTOCOL_VERSION, kind=kind, rate_hz=self.state.rate_hz,
                             channels=channels, firmware=FIRMWARE[self.state.kind])

    def _write(self, data: bytes) -> bool:
        """Write one frame without ever blocking; False when it was dropped.

        When the kernel buffer takes only part of a frame, the rest is kept and goes out first on a
        later write (frames are never torn), and frames that find it still waiting are dropped. A
        blocking write here once kept a device alive after its station died: nobody read, so the write
        never returned and the SIGTERM flag was never seen."""
        if self.master is None:
            return False
        try:
            if self._unsent:
                n = os.write(self.master, self._unsent)
                self._unsent = self._unsent[n:]
                if self._unsent:
                    return False
            n = os.write(self.master, data)
            if n < len(data):
                self._unsent = data[n:]
            return True
        except BlockingIOError:
            return False
        except OSError as exc:  # EIO while no host has the slave open
            if exc.errno != errno.EIO:
                raise
            return False

    def _read_host(self) -> None:
        if self.master is None:
            return
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            self._host_attached = True
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no host attached
                self._host_attached = False
                return
            raise
        self._host_attached = True
        for msg in self._rx.feed(data):
            if isinstance(msg, protocol.RequestInfo):
                self._write(protocol.encode_frame(self._info()))
            elif isinstance(msg, protocol.SetLeds) and self.state.kind == "board":
                if self.state.board.set_leds(msg.leds):
                    self._send_now()
            elif isinstance(msg, protocol.SetRate):
                if 1 <= msg.rate_hz <= 2000:
                    self.state.rate_hz = msg.rate_hz
                    self._retime = True
                self._write(protocol.encode_frame(self._info()))

    # --- control ---------------------------------------------------------------------------------
    def open_control(self) -> None:
        if self.control_path is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.control_path.unlink()
        self.ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.ctl.bind(str(self.control_path))
        self.ctl.setblocking(False)

    def _poll_control(self) -> None:
        if self.ctl is None:
            return
        while True:
            try:
                data, addr = self.ctl.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            reply = self.handle_command(data)
            if addr:
                with contextlib.suppress(OSError):
                    self.ctl.sendto(json.dumps(reply).encode(), addr)

    def _wait(self, timeout: float) -> None:
        """Wait up to `timeout` s, handling a control command or host bytes as soon as one comes.

        One select on the control socket and the pty: an idle wait costs no other system call. The pty
        is watched only while a host has it open (with none, its master reads EIO and would always be
        ready); until then the frame loop reads it once a frame, as it did every pass."""
        ctl, master = self.ctl, self.master
        watch_host = master is not None and self._host_attached
        fds: list[int] = []
        if ctl is not None:
            fds.append(ctl.fileno())
        if watch_host:
            assert master is not None
            fds.append(master)
        if not fds:
            if timeout > 0:
                time.sleep(timeout)
            return
        ready, _, _ = select.select(fds, [], [], timeout)
        if not ready:
            return
        if ctl is not None and ctl.fileno() in ready:
            self._poll_control()
        if watch_host and master in ready:
            self._read_host()

    def handle_command(self, data: bytes) -> dict:
        """Apply one JSON control command; returns a reply dict (`ok` false with `error` on bad input)."""
        try:
            cmd = json.loads(data)
            if not isinstance(cmd, dict):
                raise ValueError("command must be a JSON object")
            if "wrench" in cmd:
                w = np.asarray(cmd["wrench"], float)
                if w.shape != (4,) or not np.all(np.isfinite(w)):
                    raise ValueError("wrench must be 4 finite numbers [fx, fy, m, pitch]")
                self.state.wrench, self.state.track = w, None
            if "direction" in cmd:
                d = str(cmd["direction"]).upper()
                if d not in DIRECTION_WRENCH:
                    raise ValueError(f"unknown direction {d!r}")
                self.state.wrench = DIRECTION_WRENCH[d] * float(cmd.get("scale", 1.0))
                self.state.track = None
            if "mask" in cmd:
                m = int(cmd["mask"])
                if not 0 <= m <= 0x3F:
                    raise ValueError("mask must be 0..63")
                self.state.mask, self.state.track = m, None
            if "pegs" in cmd or "wire" in cmd or "tap" in cmd:
                self._board_command(cmd)
            if "script" in cmd:
                from hardware.virtual.script import load_button_script, load_pedal_script

                loader = load_pedal_script if self.state.kind == "pedal" else load_button_script
                self.state.track, self.state.track_t0 = loader(str(cmd["script"])), time.monotonic()
            action = cmd.get("action")
            if action == "unplug":
                self.unplug()
            elif action == "replug":
                if not self.state.plugged:
                    self.plug()
            elif action == "inject":
                kind = cmd.get("kind")
                if kind not in ("crc", "drop", "garbage", "unknown", "truncate"):
                    raise ValueError("inject kind must be crc, drop, garbage, unknown or truncate")
                self.state.injections.append(Injection(kind=kind, count=int(cmd.get("count", 1))))
            elif action not in (None, "status"):
                raise ValueError(f"unknown action {action!r}")
        except (ValueError, TypeError, json.JSONDecodeError) as exc:
            return {"ok": False, "error": str(exc)}
        except Exception as exc:  # a bad script file, for one: report it, keep running
            return {"ok": False, "error": str(exc)}
        st = self.state
        return {"ok": True, "port": self.port, "plugged": st.plugged, "seq": st.seq, "rate_hz": st.rate_hz,
                "frames_sent": st.frames_sent, "frames_dropped": st.frames_dropped,
                "wrench": st.wrench.tolist(), "mask": st.mask, "scripted": st.track is not None,
                **({"board": {"pressed": st.board.pressed, "leds": st.board.leds, "wire": st.board.wire}}
                   if st.kind == "board" else {}),
                # t_us of a frame is micros since this monotonic instant (CLOCK_MONOTONIC is
                # system-wide, so a host can turn t_us into a send time for latency figures)
                "t_boot_monotonic": self._t_boot}

    def _board_command(self, cmd: dict) -> None:
        """`pegs` (the mask held), `tap` (peg 1..5 pressed and released) and `wire` (touching): a change
        goes out at once, as the board's Mega sends it (a tap is two frames, however short)."""
        if self.state.kind != "board":
            raise ValueError("pegs, tap and wire are a task board's commands")
        board = self.state.board
        if "pegs" in cmd:
            if board.press(_mask(cmd["pegs"])):
                self._send_now()
        if "tap" in cmd:
            peg = cmd["tap"]
            if isinstance(peg, bool) or not isinstance(peg, int) or not 1 <= peg <= protocol.BOARD_PEGS:
                raise ValueError(f"tap must be a peg number 1..{protocol.BOARD_PEGS}, got {peg!r}")
            bit = 1 << (peg - 1)
            for held in (board.pressed | bit, board.pressed & ~bit):
                if board.press(held):
                    self._send_now()
        if "wire" in cmd:
            if not isinstance(cmd["wire"], bool):
                raise ValueError(f"wire must be true (the ring touches) or false, got {cmd['wire']!r}")
            if board.touch(cmd["wire"]):
                self._send_now()

    def _send_now(self) -> None:
        """A frame off the schedule (a board's change); the schedule's frames go on as before."""
        if not self.state.plugged or self.master is None:
            return
        frame = self._next_frame(time.monotonic())
        if frame:
            if self._write(frame):
                self.state.frames_sent += 1
            else:
                self.state.frames_dropped += 1

    # --- frames ----------------------------------------------------------------------------------
    def _next_frame(self, t_now: float) -> bytes:
        st = self.state
        t_us = int((t_now - self._t_boot) * 1e6) & 0xFFFFFFFF
        if st.kind == "board":
            board_msg = st.board.frame(st.seq, t_us)
            st.seq = (st.seq + 1) & 0xFFFFFFFF
            return self._inject(board_msg) if st.injections else protocol.encode_frame(board_msg)
        if st.kind == "pedal":
            assert self._foot is not None and self._counts is not None
            if st.track is not None:
                exact = self._foot.track_counts(st.track, t_now - st.track_t0)
            else:
                exact = self._foot.exact_counts(st.wrench)
            adc = self._counts.next(exact, self.rng, self.noise_counts)
            seq, st.seq = st.seq, (st.seq + 1) & 0xFFFFFFFF
            if st.injections:
                return self._inject(protocol.Sample(seq=seq, t_us=t_us, adc=_ADC_LE.unpack(adc)))
            return protocol.encode_sample_frame(seq, t_us, adc)
        else:
            mask = st.mask
            if st.track is not None:
                mask = int(st.track.step_at(t_now - st.track_t0)[0])
            msg: protocol.Message = protocol.Buttons(seq=st.seq, t_us=t_us, mask=mask)
        st.seq = (st.seq + 1) & 0xFFFFFFFF
        if st.injections:
            return self._inject(msg)
        return protocol.encode_frame(msg)

    def _inject(self, msg: protocol.Message) -> bytes:
        inj = self.state.injections[0]
        inj.count -= 1
        if inj.count <= 0:
            self.state.injections.pop(0)
        frame = protocol.encode_frame(msg)
        if inj.kind == "drop":
            return b""
        if inj.kind == "crc":  # a good body with a wrong CRC: exactly one CRC failure at the host
            body = protocol.encode_body(msg)
            crc = (protocol.crc16_ccitt_false(body) ^ 0x0001).to_bytes(2, "little")
            return protocol.cobs_encode(body + crc) + b"\x00"
        if inj.kind == "garbage":  # line noise that is not valid COBS: one undecodable frame
            return b"\x00\x20" + b"\x55" * 5 + b"\x00" + frame
        if inj.kind == "truncate":
            return frame[: len(frame) // 2] + b"\x00"
        # unknown: a well-formed frame of a type the station doesn't know, then the real frame
        body = bytes([0x7E]) + b"\x01\x02\x03"
        crc = protocol.crc16_ccitt_false(body).to_bytes(2, "little")
        return protocol.cobs_encode(body + crc) + b"\x00" + frame

    def run(self) -> None:
        self.open_control()
        self.plug()
        print(f"PORT {self.port}", flush=True)
        lifeline.on_sigterm(self._stop)  # ends the process within a second even if the loop is stuck
        # the handlers only ask: the loop unplugs and replugs between frames, never mid-write
        signal.signal(signal.SIGUSR1, lambda *_: setattr(self, "_plug_request", "unplug"))
        signal.signal(signal.SIGUSR2, lambda *_: setattr(self, "_plug_request", "replug"))
        self._retime = False
        t0 = time.monotonic()
        n = 0
        waited = False  # this pass follows a wait that handled whatever input had come
        try:
            while self._running:
                if self._plug_request is not None:
                    req, self._plug_request = self._plug_request, None
                    if req == "unplug":
                        self.unplug()
                    elif not self.state.plugged:
                        self.plug()
                period = 1.0 / self.state.rate_hz
                due = t0 + n * period
                now = time.monotonic()
                if due > now:
                    self._wait(due - now)  # returns early, input handled, when a command comes
                    waited = True
                    continue
                behind = int((now - due) / period)
                if behind > MAX_CATCH_UP_FRAMES:  # the process was stopped: resume, don't flood
                    n += behind
                    continue
                if not waited:  # a catch-up burst: a busy machine must not make commands time out
                    self._wait(0.0)
                waited = False
                if not self._host_attached:  # the pty is not watched: see a host that opens it
                    self._read_host()
                if self.state.plugged:
                    try:
                        frame = self._next_frame(now)
                    except Exception:  # a bad script row or a model failure: hold, never exit
                        log.exception("frame %d could not be made; sending the last one again", n)
                        frame = self._last_frame
                    self._last_frame = frame
                    if frame:
                        if self._write(frame):
                            self.state.frames_sent += 1
                        else:
                            self.state.frames_dropped += 1
                n += 1
                if self._retime:  # a new rate starts a new absolute time base
                    self._retime = False
                    t0, n = time.monotonic(), 0
        finally:
            self.unplug()
            if self.ctl is not None:
                self.ctl.close()
                with contextlib.suppress(FileNotFoundError, TypeError):
                    if self.control_path is not None:  # (it is: the control socket was made there)
                        self.control_path.unlink()

    def _stop(self, *_: object) -> None:
        self._running = False


class _VirtualFoot:
    """Foot wrench -> pedal equilibrium (the foot strapped in) -> 8 cell forces -> ADC counts with noise."""

    def __init__(self, calibration_file: Path | None) -> None:
        from hardware.pedal.calibration import Calibration
        from hardware.pedal.geometry import DEFAULT_GEOMETRY

        self.geom = DEFAULT_GEOMETRY
        self.cal = Calibration.load(calibration_file) if calibration_file else Calibration.default()
        self._last_wrench: np.ndarray | None = None
        self._last_forces: np.ndarray | None = None
        self._guess: Equilibrium | None = None
        self._exact_of: np.ndarray | None = None  # the forces _exact was made from
        self._exact: np.ndarray | None = None
        self._knots: dict[bytes, np.ndarray] = {}  # exact counts at the wrenches of solved track knots
        self._span: tuple[object, int, int, np.ndarray, np.ndarray] | None = None  # (track, i, j, counts j, j+1)

    def forces(self, wrench: np.ndarray) -> np.ndarray:
        from hardware.pedal.foot import DEFAULT_FOOT
        from hardware.pedal.statics import FootWrench, equilibrium

        last_forces = self._last_forces  # set together with _last_wrench
        if self._last_wrench is not None and last_forces is not None and np.array_equal(wrench, self._last_wrench):
            return last_forces
        # Warm-start along a smooth push (1 kHz ramps); after a jump start cold: the solid-strut model
        # has more than one equilibrium far from home, and a far-away guess can land in the wrong one.
        near = self._last_wrench is not None and np.max(np.abs(wrench - self._last_wrench)) < 1.0
        # The foot is strapped in (3.5): it holds x and yaw, so a firm push does not buckle a solid guide.
        eq = equilibrium(
            FootWrench(*map(float, wrench)), self.geom, guess=self._guess if near else None, foot=DEFAULT_FOOT
        )
        self._guess = eq
        self._last_wrench, self._last_forces = wrench.copy(), np.asarray(eq.forces8, float)
        return self._last_forces

    def exact_counts(self, wrench: np.ndarray) -> np.ndarray:
        """The cells' counts under `wrench` before noise and rounding (floats); the same array while the
        wrench holds."""
        f = self.forces(wrench)
        if f is not self._exact_of or self._exact is None:
            self._exact = self.cal.offset_counts + f / self.cal.newtons_per_count
            self._exact_of = f
        return self._exact

    def track_counts(self, track: Track, t: float) -> np.ndarray:
        """The exact counts `t` s into a wrench track, solved at knots at most `TRACK_STEP` apart.

        Between two knots of the track the push moves on a straight line; the pedal is solved at points
        on it no further apart than `TRACK_STEP` (0.15 N, 0.015 N·m: a ramp of 18 N in 0.6 s is 120
        solves instead of 600) and the counts are interpolated between them, less than half an ADC count
        from a solve every frame over the A3.3 script (tests/hardware/test_virtual_frames.py), so the
        rounded counts are the same or one apart. The solved points are kept (up to `KNOT_CACHE`): a
        script that repeats a push (A3.3 does each direction three times) solves it once."""
        if len(track.t) == 0:
            return self.exact_counts(np.zeros(4))
        i, w = track.segment(t)
        if w == 0.0:
            return self._knot(track.values[i])
        v0, v1 = track.values[i], track.values[i + 1]
        steps = max(1, math.ceil(float(np.max(np.abs(v1 - v0) / TRACK_STEP))))
        x = w * steps
        j = min(int(x), steps - 1)
        span = self._span
        if span is None or span[0] is not track or span[1] != i or span[2] != j:
            a_counts = self._knot(v0 + (v1 - v0) * (j / steps))
            b_counts = self._knot(v1 if j + 1 == steps else v0 + (v1 - v0) * ((j + 1) / steps))
            self._span = span = (track, i, j, a_counts, b_counts)
        ca, cb = span[3], span[4]
        if ca is cb:  # a hold: the same counts every frame
            return ca
        a = x - j
        return (1.0 - a) * ca + a * cb

    def _knot(self, wrench: np.ndarray) -> np.ndarray:
        key = wrench.tobytes()
        counts = self._knots.get(key)
        if counts is None:
            counts = self.cal.offset_counts + self.forces(wrench) / self.cal.newtons_per_count
            if len(self._knots) >= KNOT_CACHE:
                self._knots.clear()
            self._knots[key] = counts
        return counts

    def counts(self, wrench: np.ndarray, rng: np.random.Generator, noise: float) -> tuple[int, ...]:
        """One frame's counts: exact counts + N(0, noise) per channel, rounded, clipped to 10 bits."""
        exact = self.exact_counts(wrench)
        noisy = exact + rng.normal(0.0, noise, 8) if noise > 0 else exact
        return tuple(int(c) for c in np.clip(np.rint(noisy), 0, 1023))


_ADC_LE = struct.Struct("<8H")  # a SAMPLE's counts as the wire carries them


class _CountStream:
    """The counts of successive pedal frames, as packed little-endian u16 (what a SAMPLE carries).

    Given each frame's exact counts, the counts `_VirtualFoot.counts` gives, frame for frame, with the
    same draws from `rng` in the same order, so the same seed makes the same frames; only the work is
    spread: the standard normals for `NOISE_BLOCK_FRAMES` frames come from one call (noise = scale × a
    standard normal, bit for bit what `rng.normal(0, noise, 8)` returns), and while the exact counts
    are the same array (a held push) they are rounded, clipped and packed for `COUNTS_CHUNK_FRAMES`
    frames at once. New counts are used from the very frame they arrive in. It owns the stream of the
    `rng` it is given: nothing else may draw from it in between.
    """

    def __init__(self) -> None:
        self._exact: np.ndarray | None = None  # the exact counts _packed was made from
        self._rng: np.random.Generator | None = None
        self._z = np.empty((0, 8))  # a block of standard normals, one row a frame
        self._i = 0  # the next unused row of _z
        self._noise = 0.0  # the noise scale _packed was made with
        self._packed = b""  # the packed counts of rows [_start, _end) of _z (of the one frame, noise 0)
        self._start = self._end = 0

    def next(self, exact: np.ndarray, rng: np.random.Generator, noise: float) -> bytes:
        fresh = exact is not self._exact or noise != self._noise or rng is not self._rng
        if fresh:
            self._exact = exact
            if rng is not self._rng:  # another generator: its stream starts where it is
                self._rng, self._z, self._i = rng, np.empty((0, 8)), 0
            self._noise = noise
            self._start = self._end = self._i  # nothing packed for these counts yet
        if not noise > 0:  # no draws: every frame has the same counts
            if fresh or self._end != -1:
                self._packed = np.clip(np.rint(exact), 0, 1023).astype("<u2").tobytes()
                self._end = -1
            return self._packed
        i = self._i
        if not self._start <= i < self._end:
            if i >= len(self._z):
                self._z, i = rng.standard_normal((NOISE_BLOCK_FRAMES, 8)), 0
            # right after a change only this frame: a moving foot changes the counts every frame
            end = min(i + (1 if fresh else COUNTS_CHUNK_FRAMES), len(self._z))
            noisy = exact + noise * self._z[i:end]
            self._packed = np.clip(np.rint(noisy), 0, 1023).astype("<u2").tobytes()
            self._start, self._end = i, end
        self._i = i + 1
        k = 16 * (i - self._start)
        return self._packed[k : k + 16]


def _mask(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= protocol.PEG_MASK_ALL:
        raise ValueError(f"pegs must be a mask of the {protocol.BOARD_PEGS} pegs (0..{protocol.PEG_MASK_ALL}), "
                         f"got {value!r}")
    return value


def script_track(kind: DeviceKind, spec: str | None) -> Track | None:
    """The --script argument of a device command line as a track (ScriptError names what is wrong)."""
    from hardware.virtual.script import ScriptError, load_button_script, load_pedal_script

    if not spec:
        return None
    if kind == "board":
        raise ScriptError("a task board plays no script: its pegs and wire are driven by commands")
    return (load_pedal_script if kind == "pedal" else load_button_script)(spec)


def main_device(kind: DeviceKind, args: argparse.Namespace) -> int:  # called by __main__
    from hardware.virtual.script import ScriptError

    a = args
    try:
        track = script_track(kind, a.script)
    except ScriptError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    dev = VirtualDevice(kind, rate_hz=a.rate, link=a.link, control=a.control, track=track,
                        noise_counts=getattr(a, "noise", 0.0), seed=a.seed,
                        calibration_file=getattr(a, "calibration", None))
    if track is not None:
        dev.state.track_t0 = time.monotonic()
    if getattr(a, "watch_stdin", False):
        lifeline.watch_parent(fd=sys.stdin.fileno())  # the station holds the other end: its death is EOF
    dev.run()
    return 0


class EmbeddedBoard:
    """A virtual task board behind a pty, driven by another loop (the virtual controller's, whose simulated
    contacts press its buttons and touch its wire): the same frames, INFO and SET_LEDS as `python -m
    hardware.virtual board`, with no loop of its own. Call `service` often (every 4 ms cycle), `changed`
    after changing `state`, `close` at the end."""

    def __init__(self, link: Path | None = None) -> None:
        self.device = VirtualDevice("board", rate_hz=protocol.BOARD_RATE_HZ, link=link)
        self.port = self.device.plug()
        self._next = time.monotonic()

    @property
    def state(self) -> BoardState:
        return self.device.state.board

    def service(self, now: float | None = None) -> None:
        """Read what the host sent (SET_LEDS, REQUEST_INFO) and send the scheduled 200 Hz frame when due."""
        now = time.monotonic() if now is None else now
        self.device._read_host()
        if now >= self._next:
            period = 1.0 / self.device.state.rate_hz
            self._next = max(self._next + period, now - period)  # after a stall: on from now, no burst
            self.device._send_now()

    def changed(self) -> None:
        """The board's state changed: a frame at once (SPEC §5)."""
        self.device._send_now()

    def close(self) -> None:
        self.device.unplug()
