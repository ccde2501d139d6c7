"""The virtual controller: a process that speaks EGM like an IRC5, owning pybullet's IRB120 and a board.

``python -m app.sim.controller [--station HOST:PORT]`` sends an ``EgmRobot`` message to the station's
EGM port (default 127.0.0.1:6510) every 4 ms by its own clock, follows each ``EgmSensor`` answer's
joint target within the SPEC §2 joint ranges and speeds, and holds the arm when the station is silent
for the comm timeout, as hardware/arm/rapid/FootStationEGM.mod makes a real IRC5 do (issue 21; the
rules are `hardware.arm.irc5`, tested on a stepped clock). The station's side is
`hardware.arm.egm.EgmSensorLink`; nothing here is shared with it but the protobuf module and the limits.

Why here and not ``python -m hardware.virtual arm`` as the issue names it: the process owns the
pybullet arm and its boards (`app.sim.arm.ArmSim`), and nothing in ``hardware/`` may import ``app/``
(tests/test_layout.py). Until issue 25 moves the simulation down, the controller lives beside it.

First stdout line ``EGM <local host>:<port> -> <station host>:<port>``; with ``--watch-stdin`` it ends
when stdin closes (its parent died), and SIGTERM or Ctrl-C end it within a second
(`hardware.lifeline`). Its last stdout line is ``STATUS {json}``: its counters (`ControllerStatus`).
With ``--board-link PATH`` it also opens the task boards' Mega as a pty (SPEC §5 BOARD frames at 200 Hz
and on every change, SET_LEDS obeyed) whose buttons the simulated pin presses and whose wire the ring
touches; with ``--control PATH`` it takes scene commands (the board and tool in use, JSON on a UNIX
datagram socket) and sends the simulation's wrong hits back to whoever asked last. The station starts it
so with ``STATION_ARM=virtual`` (`app.sim.controller_process`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import select
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from app.sim.arm import ArmSim, ArmState
from app.sim.boards import PegBoard, WireBoard, load_peg_board, load_wire_boards
from app.sim.events import PinHitWrong, PinOffButton, PinOnButton, RingTouchesWire
from app.sim.irb120 import forward_kinematics
from app.transforms import quat_xyzw_from_matrix
from hardware import lifeline
from hardware.arm.egm import (
    DEFAULT_PORT,
    MAX_DATAGRAM,
    MOTORS_ON,
    RAPID_RUNNING,
    Address,
    EgmDecodeError,
    Pose,
    SensorTarget,
    decode_sensor,
    encode_robot,
)
from hardware.arm.irc5 import COMM_TIMEOUT_S, RESUME_REACH_S, EgmFollower, FrameClock, Irc5Config
from hardware.arm.limits import N_JOINTS
from hardware.virtual.device import EmbeddedBoard

log = logging.getLogger(__name__)

ToolChoice = Literal["pin", "ring"]
SWITCH_DEPTH_MM = 0.5  # a peg button's switch closes this far into its travel (PressCriterion's depth)


@dataclass(frozen=True, slots=True)
class ControllerStatus:
    """What the controller counted since it started (its last stdout line, ``STATUS {json}``)."""

    sent: int  # EgmRobot messages sent (seqno 1..sent)
    skipped_cycles: int  # 4 ms frames whose deadline passed in a stall: never sent, the clock went on
    last_tm_ms: int  # the latest message's header tm
    answers: int  # usable EgmSensor answers read
    superseded: int  # answers replaced by a newer one before the frame that would have applied it
    followed: int  # answers whose target the arm took
    refused: int  # answers out of reach after a comm timeout: not taken, the arm kept holding
    corrupt: int  # datagrams from the station that were not a usable EgmSensor joint target
    foreign: int  # datagrams from another address than the station's: ignored
    comm_timeouts: int  # the station silent for the comm timeout: the arm held
    resumes: int  # following again after a comm timeout
    socket_errors: int  # failed sends and reads (the station's port closed, say)
    contact_events: int  # contact events pybullet found (not yet sent as board frames)
    blocked: int  # frames a solid (a bottomed cap, a peg's side, the plate) stopped part of the arm's move
    egm_state: int  # the egm.proto MCI state of the latest message
    joints_deg: tuple[float, ...]  # where the arm is

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def parse_address(text: str, *, default_port: int = DEFAULT_PORT) -> Address:
    """``HOST:PORT`` (or ``HOST``) as a numeric (ip, port), the host resolved once."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, str(default_port)
    port = int(port_text)
    if not 0 < port < 65536:
        raise ValueError(f"port out of range: {port}")
    infos = socket.getaddrinfo(host or "127.0.0.1", port, socket.AF_INET, socket.SOCK_DGRAM)
    return str(infos[0][4][0]), port


def flange_pose(q_rad: NDArray[np.float64]) -> Pose:
    """tool0 in the robot's base frame (wobj0), mm and quaternion w-x-y-z: EGM's feedBack.cartesian."""
    T = forward_kinematics(q_rad)
    x, y, z, w = quat_xyzw_from_matrix(T[:3, :3])
    return Pose((float(T[0, 3]), float(T[1, 3]), float(T[2, 3])), (w, x, y, z))


class VirtualController:
    """One EGM session of the virtual IRC5: `run()` until `stop()` (a signal handler may call it).

    The cycle, once per 4 ms frame on absolute deadlines (`FrameClock`): read every answer that came
    since the previous frame (the newest is applied, as an IRC5 applies the latest correction), let
    `EgmFollower` apply the comm timeout and move the joints, place pybullet's arm there (its contacts
    found), send the frame. ``sim`` is created and used on the calling thread only (pybullet)."""

    def __init__(
        self,
        sim: ArmSim,
        station: Address,
        *,
        config: Irc5Config | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        board: EmbeddedBoard | None = None,
        control: Path | None = None,
    ) -> None:
        self.sim = sim
        self.board = board  # the task boards' Mega, pressed and touched by the simulated tool
        self._ctl: socket.socket | None = None
        self._ctl_path = control
        self._listener: str | None = None  # who asked last on the control socket: sim events go there
        if control is not None:
            with contextlib.suppress(FileNotFoundError):
                control.unlink()
            self._ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._ctl.bind(str(control))
            self._ctl.setblocking(False)
        self.station = station
        self.config = config or Irc5Config()
        self._clock_ns = clock_ns
        bind_host = "127.0.0.1" if station[0].startswith("127.") else "0.0.0.0"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((bind_host, 0))
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self.address: Address = (bind_host, int(sock.getsockname()[1]))
        self.follower = EgmFollower(sim.q, self.config)
        self._running = True
        self._pending: SensorTarget | None = None
        self._sent = self._answers = self._superseded = self._corrupt = self._foreign = 0
        self._flange_q = b""
        self._flange_pose = flange_pose(np.zeros(6))
        self._socket_errors = self._contact_events = self._blocked = 0
        self._last_tm_ms = 0
        self._clock: FrameClock | None = None
        self._placed: NDArray[np.float64] | None = None  # the joints pybullet's arm was last placed at

    def stop(self) -> None:
        """Ask `run` to end after the current frame (safe from a signal handler)."""
        self._running = False

    def close(self) -> None:
        self._sock.close()
        if self._ctl is not None:
            self._ctl.close()
            with contextlib.suppress(FileNotFoundError, TypeError):
                if self._ctl_path is not None:
                    self._ctl_path.unlink()

    def run(self, *, frames: int | None = None) -> ControllerStatus:
        """Send frames until `stop()` (or ``frames`` of them); returns the counters."""
        cycle_ns = round(self.config.cycle_s * 1e9)
        clock = self._clock = FrameClock(self._clock_ns(), cycle_ns)
        prev_ms = 0
        while self._running and (frames is None or self._sent < frames):
            self._wait_until(clock.due_ns())
            if not self._running:
                break
            self._read_answers()
            n, skipped = clock.take(self._clock_ns())
            if skipped:
                log.debug("virtual controller: %d frames skipped after a stall", skipped)
            tm_ms = round(n * self.config.cycle_s * 1000.0)
            pending, self._pending = self._pending, None
            if pending is not None:
                self.follower.answer(pending.joints_rad, tm_ms)
            q = self.follower.advance(tm_ms)
            state = None
            if self._placed is None or not np.array_equal(q, self._placed):  # still: the same contacts
                # the pin stands on a bottomed cap and stops at a peg's side or the plate; the ring passes
                # through the wire (each touch scored): the station's move to a wire run's start goes up,
                # across and down, which on the real bench the experimenter does by hand off the wire
                state = self.sim.place(q, dt=(tm_ms - prev_ms) / 1000.0 if self._sent else None,
                                       solids=self.sim.tool == "pin")
                if state.blocked:  # a solid stopped the tool: the arm is where it stands, not where it was sent
                    q = self.follower.q = np.array(state.q_rad)
                    self._blocked += 1
                self._contact_events += len(state.events)
                self._placed = q.copy()
            prev_ms = tm_ms
            self._send(tm_ms, q)
            self._contacts(state)
        return self.status()

    # --- the cycle's parts -----------------------------------------------------------------------
    def _wait_until(self, due_ns: int) -> None:
        """Sleep until ``due_ns`` (or until `stop`), serving scene commands as they come.

        Answers wait in the socket for the frame (`run` reads them all first): an IRC5 applies the
        newest correction once per cycle, so waking for each one would only cost a wake-up."""
        while self._running:
            remaining_s = (due_ns - self._clock_ns()) / 1e9
            if remaining_s <= 0.0:
                return
            try:
                ready, _, _ = select.select([] if self._ctl is None else [self._ctl], [], [], remaining_s)
            except InterruptedError:  # a signal: check the flag, wait on
                continue
            if ready:
                self._commands()

    # --- the scene: boards, tool, contacts (the virtual bench's; a real IRC5 has none of this) -----
    def _contacts(self, state: ArmState | None) -> None:
        """The tool's contacts of this frame (None: the arm did not move, nothing changed): presses and the
        wire on the board's pty (SPEC §5), wrong hits (a peg's side, the board plate) to the station's scene
        socket, marked as the simulation's."""
        board = self.board
        changed = False
        for ev in (state.events if state is not None else ()):
            if board is not None and isinstance(ev, PinOnButton):
                # the button's switch closes 0.5 mm into its travel (PressCriterion's depth)
                if ev.depth_mm >= SWITCH_DEPTH_MM:
                    changed |= board.state.press(board.state.pressed | (1 << ev.button_id))
            elif board is not None and isinstance(ev, PinOffButton):
                changed |= board.state.press(board.state.pressed & ~(1 << ev.button_id))
            elif board is not None and isinstance(ev, RingTouchesWire):
                changed |= board.state.touch(ev.touching)
            elif isinstance(ev, PinHitWrong):
                self._tell({"event": "wrong_hit", "kind": ev.kind, "body": ev.body})
        if board is not None:
            if changed:
                board.changed()
            board.service()

    def _tell(self, msg: dict) -> None:
        if self._ctl is None or self._listener is None:
            return
        try:
            self._ctl.sendto(json.dumps(msg).encode(), self._listener)
        except OSError as exc:  # the station's socket went away: it asks again when it is back
            log.debug("virtual controller: scene event not delivered: %s", exc)
            self._listener = None

    def _commands(self) -> None:
        assert self._ctl is not None
        while True:
            try:
                data, addr = self._ctl.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            try:
                reply = self.scene_command(json.loads(data))
            except (ValueError, TypeError, KeyError) as exc:
                reply = {"ok": False, "error": str(exc)}
            if addr:
                self._listener = addr
                with contextlib.suppress(OSError):
                    self._ctl.sendto(json.dumps(reply).encode(), addr)

    def scene_command(self, cmd: dict) -> dict:
        """``{"tool": "pin"|"ring"}``, ``{"board": "peg", "arrangement": k}`` or ``{"board": "wire:<name>"}``
        (what the experimenter changes on a real bench by hand), ``{}``: the status. The board's buttons
        and wire are released with the old board."""
        self._placed = None  # a new tool or board: the next frame finds the contacts afresh
        if "tool" in cmd:
            self.sim.set_tool(cmd["tool"])
        if "board" in cmd:
            self.sim.load_board(_board(str(cmd["board"]), int(cmd.get("arrangement", 0))))
            if self.board is not None and (self.board.state.press(0) | self.board.state.touch(False)):
                self.board.changed()
        return {"ok": True, "tool": self.sim.tool, "status": self.status().as_dict()}

    def _read_answers(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return
            except ConnectionRefusedError:  # a message met the station's closed port (ICMP)
                self._socket_errors += 1
                continue
            except OSError as exc:
                self._socket_errors += 1
                log.debug("virtual controller read: %s", exc)
                return
            if (str(addr[0]), int(addr[1])) != self.station:
                self._foreign += 1
                continue
            try:
                answer = decode_sensor(data)
            except EgmDecodeError as exc:
                self._corrupt += 1
                log.debug("virtual controller: corrupt answer: %s", exc)
                continue
            self._answers += 1
            if self._pending is not None:
                self._superseded += 1
            self._pending = answer

    def _send(self, tm_ms: int, q: NDArray[np.float64]) -> None:
        f = self.follower
        data = encode_robot(
            seqno=self._sent + 1, tm_ms=tm_ms, joints_rad=q, planned_rad=f.target, pose=self._flange(q),
            time_us=tm_ms * 1000, motor_state=MOTORS_ON, rapid_state=RAPID_RUNNING, egm_state=f.egm_state,
            convergence_met=bool(np.array_equal(q, f.target)),
        )
        self._last_tm_ms = tm_ms
        self._sent += 1  # the seqno is used up even if the send fails, as a datagram lost on the way
        try:
            self._sock.sendto(data, self.station)
        except OSError as exc:  # ECONNREFUSED from an earlier ICMP, a full buffer: the clock goes on
            self._socket_errors += 1
            log.debug("virtual controller send: %s", exc)

    def _flange(self, q: NDArray[np.float64]) -> Pose:
        """`flange_pose`, solved again only when the joints moved (a standing arm sends the same pose)."""
        key = q.tobytes()
        if key != self._flange_q:
            self._flange_q, self._flange_pose = key, flange_pose(q)
        return self._flange_pose

    def status(self) -> ControllerStatus:
        f = self.follower.status()
        return ControllerStatus(
            sent=self._sent, skipped_cycles=self._clock.skipped if self._clock else 0, last_tm_ms=self._last_tm_ms,
            answers=self._answers, superseded=self._superseded, followed=f.followed, refused=f.refused,
            corrupt=self._corrupt, foreign=self._foreign, comm_timeouts=f.comm_timeouts, resumes=f.resumes,
            socket_errors=self._socket_errors, contact_events=self._contact_events, blocked=self._blocked, egm_state=f.egm_state,
            joints_deg=tuple(round(math.degrees(v), 6) for v in self.follower.q),
        )


def make_sim(*, tool: ToolChoice, board: str, arrangement: int, q0_deg: list[float] | None) -> ArmSim:
    """pybullet's IRB120 with its tool, the board (``none``, ``peg``, ``wire:<name>``) and start joints."""
    sim = ArmSim(tool=tool)
    try:
        if board != "none":
            sim.load_board(_board(board, arrangement))
        if q0_deg is not None:
            sim.reset(q=np.radians(q0_deg))
    except BaseException:
        sim.close()
        raise
    return sim


def _board(board: str, arrangement: int) -> PegBoard | WireBoard:
    if board == "peg":
        return load_peg_board().board(arrangement)
    if board.startswith("wire:"):
        boards = load_wire_boards()
        name = board.split(":", 1)[1]
        if name not in boards:
            raise ValueError(f"no wire board {name!r}; there are {sorted(boards)}")
        return boards[name]
    raise ValueError(f"board must be none, peg or wire:<name>, got {board!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m app.sim.controller", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--station", default=f"127.0.0.1:{DEFAULT_PORT}",
                   help="the station's EGM address, HOST:PORT (default 127.0.0.1:6510)")
    p.add_argument("--comm-timeout", type=float, default=COMM_TIMEOUT_S,
                   help="seconds without an answer before the arm holds (default 0.1, as FootStationEGM.mod)")
    p.add_argument("--resume-reach", type=float, default=RESUME_REACH_S,
                   help="after a timeout, follow an answer only within this many seconds of joint travel (0.05)")
    p.add_argument("--tool", choices=("pin", "ring"), default="pin", help="the tool on the flange")
    p.add_argument("--board", default="none", help="none, peg or wire:<name> (experiments/boards)")
    p.add_argument("--arrangement", type=int, default=0, help="the peg board's arrangement")
    p.add_argument("--q0", help="start joints, six comma-separated degrees (default: the sim's home)")
    p.add_argument("--board-link", type=Path,
                   help="open the task boards' Mega as a pty (SPEC §5 BOARD frames, pressed and touched by the "
                        "simulated tool) and keep a symlink to it here")
    p.add_argument("--control", type=Path,
                   help="UNIX datagram socket for the scene: the tool and the board in use (JSON), and the "
                        "simulation's wrong hits back to whoever asked last")
    p.add_argument("--watch-stdin", action="store_true",
                   help="exit when stdin closes (the parent holds a pipe, so its death ends the controller)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        station = parse_address(args.station)
        config = Irc5Config(comm_timeout_s=args.comm_timeout, resume_reach_s=args.resume_reach)
        q0 = None
        if args.q0 is not None:
            q0 = [float(v) for v in args.q0.split(",")]
            if len(q0) != N_JOINTS or not all(math.isfinite(v) for v in q0):
                raise ValueError(f"--q0 needs {N_JOINTS} finite degrees, got {args.q0!r}")
        sim = make_sim(tool=args.tool, board=args.board, arrangement=args.arrangement, q0_deg=q0)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    board = None
    try:
        if args.board_link is not None:
            board = EmbeddedBoard(link=args.board_link)
        controller = VirtualController(sim, station, config=config, board=board, control=args.control)
        lifeline.on_sigterm(controller.stop)  # ends the process within a second even if the loop is stuck
        if args.watch_stdin:
            lifeline.watch_parent(fd=sys.stdin.fileno())
        host, port = controller.address
        print(f"EGM {host}:{port} -> {station[0]}:{station[1]}"
              + (f" BOARD {board.port}" if board is not None else ""), flush=True)
        try:
            status = controller.run()
        finally:
            controller.close()
        print(f"STATUS {json.dumps(status.as_dict())}", flush=True)
    finally:
        if board is not None:
            board.close()
        sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
