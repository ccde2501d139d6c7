"""The virtual controller as the station starts it (``STATION_ARM=virtual``): a child process like the pedal's.

`VirtualControllerProcess` is `hardware.virtual.launcher.VirtualProcess` (its lifeline on stdin, its log,
its short socket folder, `stop()`) running ``python -m app.sim.controller`` instead of a serial device: it
sends EGM to the station's port on 127.0.0.1, opens the task boards' Mega as a pty (`link`, the board the
station reads as STATION_BOARD_PORT) and listens for scene commands on `control_path` (the board and tool in
use; `app.control.egm_arm.VirtualScene` is the station's side).
"""

from __future__ import annotations

import socket
import sys
from pathlib import Path

from hardware.virtual.launcher import VirtualProcess


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 now: where the station listens for the controller it starts."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class VirtualControllerProcess(VirtualProcess):
    ready_prefix = "EGM "

    def __init__(self, *, station_port: int, run_dir: Path | None = None, start_timeout_s: float = 60.0,
                 nice: int | None = None) -> None:
        super().__init__("arm", rate_hz=250, run_dir=run_dir, start_timeout_s=start_timeout_s, nice=nice)
        self.station_port = station_port
        self.link = self.run_dir / "board.tty"  # the controller's board: a pty behind this stable link

    def command_line(self) -> list[str]:
        return [sys.executable, "-m", "app.sim.controller", "--station", f"127.0.0.1:{self.station_port}",
                "--board-link", str(self.link), "--control", str(self.control_path), "--watch-stdin"]

    @property
    def scene_path(self) -> Path:
        """Where the station binds its end of the scene socket (short, beside the controller's)."""
        return self.control_path.with_name("arm.station")
