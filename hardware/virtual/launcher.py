"""Start, drive and stop a virtual device process from the station or a test.

`VirtualProcess` spawns `python -m hardware.virtual KIND ...`, waits for its `PORT` line, and talks to
it over its UNIX datagram control socket. It owns the process: `stop()` always ends it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Literal, TextIO

from hardware import priority

log = logging.getLogger(__name__)


class VirtualDeviceError(RuntimeError):
    """The virtual device did not start or did not answer."""


SOCKET_PATH_MAX = 100
"""Bytes of a UNIX socket path this module makes at most (Linux allows 107 and a NUL)."""


class VirtualProcess:
    """A running virtual pedal or button box: `port`/`link` to open, `command()` to drive it."""

    def __init__(
        self,
        kind: Literal["pedal", "buttons", "board", "arm"],
        *,
        rate_hz: int,
        run_dir: Path | None = None,
        script: str | None = None,
        seed: int = 0,
        noise_counts: float | None = None,
        calibration_file: Path | None = None,
        start_timeout_s: float = 15.0,
        firmware: bool = False,
        nice: int | None = None,
    ) -> None:
        self.kind = kind
        self.nice = nice  # the device's nice value once started (`hardware.priority`; None: this process's)
        # firmware=True runs the real Mega firmware on simavr (hardware.firmware sim) instead of the
        # Python imitation; the control socket and the PORT line are the same.
        self.firmware = firmware
        self.rate_hz = rate_hz
        self._own_dir = run_dir is None
        # UNIX socket paths are limited to ~107 bytes: keep the run folder short.
        self.run_dir = Path(tempfile.mkdtemp(prefix="vdev-")) if run_dir is None else run_dir
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.link = self.run_dir / f"{kind}.tty"
        # the control and reply sockets: in the run folder, unless their paths would pass the limit
        # (a deep data folder): then in a short private folder of their own, removed on stop
        longest = self.run_dir / f"{kind}.{os.getpid()}.{2**64}.rep"
        self._socket_dir = (Path(tempfile.mkdtemp(prefix="vdev-")) if len(os.fsencode(longest)) > SOCKET_PATH_MAX
                            else self.run_dir)
        self.control_path = self._socket_dir / f"{kind}.ctl"
        self.script = script
        self.seed = seed
        self.noise_counts = noise_counts
        self.calibration_file = calibration_file
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen[str] | None = None
        self.port: str | None = None
        self._sock: socket.socket | None = None
        self._cmd_lock = threading.Lock()
        self._reply_path: Path | None = None

    ready_prefix = "PORT "  # the first stdout line of a started device

    def command_line(self) -> list[str]:
        """The device's command (a subclass starts another program speaking the same way)."""
        if self.firmware:  # the firmware boots at its own default rate; the link asks for rate_hz
            cmd = [sys.executable, "-m", "hardware.firmware", "sim", self.kind]
        else:
            cmd = [sys.executable, "-m", "hardware.virtual", self.kind, "--rate", str(self.rate_hz)]
        cmd += ["--link", str(self.link), "--control", str(self.control_path), "--seed", str(self.seed),
                "--watch-stdin"]
        if self.script:
            cmd += ["--script", self.script]
        if self.noise_counts is not None and self.kind == "pedal":
            cmd += ["--noise", str(self.noise_counts)]
        if self.calibration_file is not None and self.kind == "pedal":
            cmd += ["--calibration", str(self.calibration_file)]
        return cmd

    def start(self) -> VirtualProcess:
        cmd = self.command_line()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.log_path = self.run_dir / f"{self.kind}.log"
        log_file = self.log_path.open("w")  # never a pipe nobody drains
        self._log: TextIO | None = log_file
        # stdin is the lifeline: only this process holds its write end, so the device sees EOF and
        # exits when we die, however we die (SIGKILL included)
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log_file,
                                     text=True, env=env)
        if self.nice is not None:  # its main thread runs the device's loop
            priority.set_nice(self.nice, self.proc.pid, what=f"the virtual {self.kind}")
        deadline = time.monotonic() + self.start_timeout_s
        line = ""
        assert self.proc.stdout is not None
        os.set_blocking(self.proc.stdout.fileno(), False)
        while time.monotonic() < deadline:
            chunk = self.proc.stdout.readline()
            if chunk:
                line = chunk.strip()
                break
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        if not line.startswith(self.ready_prefix):
            err = ""
            if self.proc.poll() is not None:
                log_file.flush()
                err = self.log_path.read_text(errors="replace")[-2000:]
            self.stop()
            raise VirtualDeviceError(f"virtual {self.kind} did not start (got {line!r}) {err}".strip())
        self.port = line.split(" ")[-1]  # the last word: the pty
        log.info("virtual %s on %s (link %s)", self.kind, self.port, self.link)
        return self

    @property
    def url(self) -> str:
        """The path the station opens: the stable link, which survives unplug/replug."""
        return str(self.link)

    def command(self, **cmd: Any) -> dict:
        """Send one JSON command and return the device's reply (thread-safe).

        Raises ValueError when the device refuses the command (bad input) and VirtualDeviceError when
        it is not running or does not answer."""
        with self._cmd_lock:
            if self._sock is None:
                self._reply_path = self._socket_dir / f"{self.kind}.{os.getpid()}.{id(self)}.rep"
                with contextlib.suppress(FileNotFoundError):
                    self._reply_path.unlink()
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.bind(str(self._reply_path))
            sock = self._sock
            sock.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                while True:  # a reply that came after an earlier timeout belongs to nobody now
                    sock.recv(65536)
            sock.settimeout(2.0)
            try:
                sock.sendto(json.dumps(cmd).encode(), str(self.control_path))
                reply = json.loads(sock.recv(65536))
            except TimeoutError:
                raise VirtualDeviceError(f"virtual {self.kind} did not answer a command") from None
            except OSError as exc:
                raise VirtualDeviceError(f"virtual {self.kind} is not running ({exc})") from None
        if not reply.get("ok"):
            raise ValueError(reply.get("error", "rejected"))
        return reply

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=3)
        if self.proc is not None:
            for pipe in (self.proc.stdin, self.proc.stdout):
                if pipe is not None:
                    with contextlib.suppress(OSError):
                        pipe.close()
        log_file = getattr(self, "_log", None)  # absent before start()
        if log_file is not None:
            log_file.close()
            self._log = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        for p in (self._reply_path, self.control_path, self.link):
            if p is not None:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        if self._own_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)
        if self._socket_dir != self.run_dir:
            shutil.rmtree(self._socket_dir, ignore_errors=True)

    def __enter__(self) -> VirtualProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
