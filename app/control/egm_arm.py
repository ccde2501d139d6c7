"""The arm as a device: an IRB120 on an IRC5 (or anything speaking EGM like one), clocked by its messages.

`EgmArm` is what the control loop drives when ``STATION_ARM=egm`` (docs/ARM.md): the same calls as the
simulated `app.sim.arm.ArmSim` (``step``, ``hold``, ``reset``, ``set_tool``, ``load_board``), but
each ``step`` answers the controller's newest ``EgmRobot`` message with one joint target instead of
placing a pybullet body. The loop waits on `wait` (or on `fileno` beside the serial ports) and ticks
once per message: the controller's 4 ms cycle is the loop's clock (SPEC §8), and the loop never sends
a target on its own.

Where the kinematics run: the station keeps its own model of the commanded joints (the damped least
squares of `app.sim.kinematics`, as the simulation does) and integrates the foot's velocity on it, so
the commanded motion is smooth whatever the controller's tracking lag; it is re-seated on the
*measured* joints whenever the arm must stop (`hold`: the target becomes where the arm is, so a stop
does not finish a lagging move) and whenever the command is zero (the foot in its zero region), at the
first message of a session and after the link was lost. What
the loop records and shows is the measured arm (the feedback's joints through the same forward
kinematics), not the command.

Moving to a run's start (`reset`): a real arm cannot be put anywhere at once, so it is driven there
while the request waits (the request runs on the loop's thread, which keeps answering every message):
up to a safe height, across, and down, at `EgmArmConfig.start_speed_mm_s`, in straight lines of the
tool. The RAPID side's own limits still apply (hardware/arm/rapid/FootStationEGM.mod).

Nothing here imports pybullet: a station on a real arm loads no simulation in its control process.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from app.sim.boards import Box, PegBoard, WireBoard, load_tools
from app.sim.events import PinHitWrong, SimEvent
from app.sim.irb120 import N_JOINTS, ToolName, ToolSet
from app.sim.kinematics import ArmConfig, ArmState, DLSController, clip_to_workspace, tool_yaw
from app.sim.wire_contacts import WireContacts
from app.transforms import quat_xyzw_from_matrix
from hardware.arm.egm import DEFAULT_PORT, ROBOT_CYCLE_S, EgmSensorLink, RobotState

log = logging.getLogger(__name__)


class VirtualScene:
    """The station's side of the virtual controller's scene socket (``app.sim.controller --control``).

    A real bench's boards and tools are changed by hand; the virtual controller's are changed by
    `load` (the board, the tool), and its simulated wrong hits (a peg's side, the board plate, which no
    board signals) come back as datagrams that `events` drains without waiting, on the loop's thread."""

    def __init__(self, controller_path: Path, own_path: Path) -> None:
        self.controller_path = controller_path
        self.own_path = own_path
        with contextlib.suppress(FileNotFoundError):
            own_path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(own_path))
        self._sock.setblocking(False)
        self._pending: list[SimEvent] = []

    def command(self, cmd: dict, timeout_s: float = 10.0) -> dict:
        """Send one scene command and wait for its answer (wrong hits read meanwhile are kept)."""
        try:
            self._sock.sendto(json.dumps(cmd).encode(), str(self.controller_path))
        except OSError as exc:
            raise ArmLinkError(f"the virtual controller's scene socket: {exc}") from None
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ArmLinkError(f"the virtual controller did not answer {cmd} in {timeout_s:g} s")
            ready, _, _ = select.select([self._sock], [], [], remaining)
            if not ready:
                continue
            msg = json.loads(self._sock.recv(65536))
            if "event" in msg:
                self._keep(msg)
                continue
            if not msg.get("ok"):
                raise ArmLinkError(f"the virtual controller refused {cmd}: {msg.get('error')}")
            return dict(msg)

    def events(self) -> list[SimEvent]:
        while True:
            try:
                msg = json.loads(self._sock.recv(65536))
            except (BlockingIOError, InterruptedError):
                break
            if "event" in msg:
                self._keep(msg)
        out, self._pending = self._pending, []
        return out

    def _keep(self, msg: dict) -> None:
        if msg.get("event") == "wrong_hit" and msg.get("kind") in ("peg_side", "board"):
            self._pending.append(PinHitWrong(kind=msg["kind"], body=str(msg.get("body", ""))))

    def close(self) -> None:
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            self.own_path.unlink()


class ArmLinkError(RuntimeError):
    """The arm could not do what was asked (not connected, lost during a move, start out of reach)."""


@dataclass(frozen=True, slots=True)
class EgmArmConfig:
    """Where the station listens for the controller, and how it treats it; each default says why."""

    port: int = DEFAULT_PORT  # the UDPUC port in the IRC5's configuration (hardware/arm/rapid/SIO.cfg)
    host: str = "0.0.0.0"  # listen on every interface: the controller's network is the lab's
    controller: str | None = None  # the controller's IP: messages from anyone else are ignored (None: any)
    lost_after_s: float = 0.1  # SPEC §9: a controller silent this long is a lost arm
    start_speed_mm_s: float = 50.0  # the move to a run's start: slow enough to watch and stop
    safe_height_mm: float = 150.0  # the move to a start goes over the boards at least this high (world z)
    start_tolerance_mm: float = 0.5  # the start counts as reached when the measured TCP is this close
    start_timeout_s: float = 20.0  # a move to the start that takes longer has failed (the arm is held)
    # the commanded pose runs at most this far ahead of the measured one: a controller's lag at full speed
    # (a few 4 ms cycles) is far less, and an arm that something stopped is not pushed on into it
    max_lead_mm: float = 3.0
    # the virtual controller's scene socket (STATION_ARM=virtual): boards and tools are changed through it
    scene: Path | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"port out of range: {self.port}")
        for name in ("lost_after_s", "start_speed_mm_s", "start_tolerance_mm", "start_timeout_s", "max_lead_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


class EgmArm:
    """The loop's arm over EGM. Create and use it on the loop's thread; `status` may be read anywhere."""

    clocked_by_arm = True  # the loop ticks once per controller message (app.teleop reads this)

    def __init__(self, config: ArmConfig | None = None, link: EgmArmConfig | None = None, *,
                 tools: ToolSet | None = None, tool: ToolName = "pin") -> None:
        self.config = config or ArmConfig()
        self.link_config = link or EgmArmConfig()
        self.tools = tools or load_tools()
        self._tool: ToolName = tool
        self._ctl = DLSController(self.config, self.tools.T_flange_tcp(tool))
        self._workspace: Box = self.config.workspace
        self._wire: WireContacts | None = None  # the wire board's plates, found from the measured pose
        self.link = EgmSensorLink(port=self.link_config.port, host=self.link_config.host)
        scene = self.link_config.scene
        self.scene = None if scene is None else VirtualScene(scene, scene.with_name(f"{scene.stem}.{os.getpid()}.station"))
        self._msg: RobotState | None = None  # the message this tick answers (None until one came)
        self._answered_seqno: int | None = None
        self.answered_ns = 0  # when the latest answer went out (monotonic): the loop's message -> answer
        self._last_msg_ns: int | None = None
        self._seated = False  # the model sits on the measured joints (a fresh session, after a loss)
        self._held = False
        self._w_held: float | None = None  # the held arm's manipulability, computed once per hold
        self._prev_tcp: np.ndarray | None = None
        self._fk_key: bytes | None = None  # the measured joints whose world TCP pose is `_fk_T`
        self._fk_T = np.eye(4)
        self._prev_t_ns = 0
        self.foreign = 0  # messages from another address than the configured controller's
        self.lost = 0  # times the controller fell silent for lost_after_s
        self._lost = True
        # waits for the socket until a deadline; the loop sets its own (which reads the serial ports too)
        self.waiter: Callable[[int, int], bool] | None = None

    # --- the clock ---------------------------------------------------------------------------------
    def fileno(self) -> int:
        return self.link.fileno()

    @property
    def port(self) -> int:
        return self.link.port

    def wait(self, timeout_s: float) -> RobotState | None:
        """The newest controller message not yet answered, waiting up to ``timeout_s``; None if none came."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(deadline - time.monotonic(), 0.0)
            if self.waiter is not None and remaining > 0.0:
                self.waiter(self.fileno(), time.monotonic_ns() + round(remaining * 1e9))
                remaining = 0.0
            msg = self.link.receive(remaining)
            if msg is None:
                return None
            want = self.link_config.controller
            if want is not None and msg.addr[0] != want:
                self.foreign += 1
                continue
            self._take(msg)
            return msg

    def _take(self, msg: RobotState) -> None:
        self._msg = msg
        self._last_msg_ns = msg.t_ns
        if self._lost:
            self._lost = False
            self._seated = False
        if not self._seated:  # a new session: the model starts where the arm is
            self._seat(msg.joints_rad)

    def silent_ns(self, now_ns: int) -> int | None:
        """How long the controller has been silent (None: it never spoke)."""
        return None if self._last_msg_ns is None else now_ns - self._last_msg_ns

    def mark_lost(self) -> None:
        """The loop found the controller silent for `lost_after_s`: the next message starts afresh."""
        if not self._lost:
            self._lost = True
            self.lost += 1
            self.link.reset_target()

    @property
    def answered_seqno(self) -> int | None:
        """The controller's seqno of the message answered last."""
        return self._answered_seqno

    @property
    def connected(self) -> bool:
        return not self._lost

    def _seat(self, joints_rad: tuple[float, ...]) -> None:
        self._ctl.set_q(np.asarray(joints_rad, dtype=float))
        self._w_held = None
        self.link.reset_target()
        self._seated = True

    # --- the calls of the loop (ArmSim's) ---------------------------------------------------------
    @property
    def tool(self) -> ToolName:
        return self._tool

    @property
    def workspace(self) -> Box:
        return self._workspace

    def hold(self) -> None:
        """Stop where the arm is: the model is put on the measured joints, so the next answer is there."""
        if self._msg is not None and not self._held:
            self._seat(self._msg.joints_rad)
        self._held = True

    def step(self, cmd: ArrayLike, dt: float) -> ArmState:
        """Integrate ``cmd`` (vx, vy, vz mm/s, wz rad/s, world) over ``dt`` and answer this tick's message."""
        c = np.asarray(cmd, dtype=float)
        if c.shape != (4,) or not math.isfinite(float(c.sum())):
            raise ValueError(f"cmd must be 4 finite values (vx, vy, vz mm/s, wz rad/s), got {cmd!r}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        msg = self._msg
        if msg is None:
            raise ArmLinkError("no message from the arm's controller yet")
        v = c[:3].copy()
        outside = clip_to_workspace(v, self._ctl.p_d, self._workspace, dt)
        lagging = self._bound_lead(v, msg)
        limited = singular = False
        if not c.any() and not self._held:
            # the input in its zero region: the arm stops where it is (the model on the measured joints),
            # instead of closing the last few cycles' lag; and a still arm costs no solve per message
            self.hold()
        if self._held and not c.any():  # the joints do not move: nor does their manipulability
            if self._w_held is None:
                self._w_held = self._ctl.manipulability()
            w = self._w_held
        else:
            self._w_held = None
            self._held = False
            _, limited, singular, w = self._ctl.step(v, float(c[3]), dt)
        self._answer(msg)
        return self._state(msg, limited, singular or w < self.config.manipulability_threshold, outside, w,
                           blocked=lagging)

    def _bound_lead(self, v: np.ndarray, msg: RobotState) -> bool:
        """Take out of ``v`` (in place) the part that would take the commanded TCP further than
        `EgmArmConfig.max_lead_mm` ahead of the measured one; True when the lead is at the bound."""
        lead = self._ctl.T_world_tcp[:3, 3] - self._measured_tcp(msg)
        size = float(np.linalg.norm(lead))
        if size < self.link_config.max_lead_mm:
            return False
        u = lead / size
        vu = float(v @ u)
        if vu > 0.0:
            v -= vu * u
        return True

    def _answer(self, msg: RobotState) -> None:
        if self._answered_seqno == msg.seqno:  # one answer per message (a request served in the tick)
            return
        sent = self.link.answer(msg, self._ctl.q)
        if sent is not None:
            self.answered_ns = time.monotonic_ns()
            self._answered_seqno = msg.seqno
            if not np.array_equal(sent, self._ctl.q):
                # the link's limits cut the step: the model follows what the controller was told
                self._ctl.follow(sent)

    def reset(self, *, tcp_mm: ArrayLike | None = None, yaw_rad: float = 0.0, q: ArrayLike | None = None) -> ArmState:
        """Drive the arm to a TCP pose (tool down, ``yaw_rad``) and hold it there; returns the state there.

        Over a safe height, across and down in straight lines at `start_speed_mm_s`, answering every
        message on the way. ``q`` (joints) is the simulation's; a real arm is moved by pose only."""
        if q is not None:
            raise ArmLinkError("a real arm is moved to a pose, not placed at joints")
        if self._msg is None or self._lost:
            raise ArmLinkError("the arm's controller is not sending (no EGM message in "
                               f"{self.link_config.lost_after_s * 1000:.0f} ms): check it runs FootStationEGM")
        goal = np.asarray(self.config.home_tcp_mm if tcp_mm is None else tcp_mm, dtype=float)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise ValueError("tcp_mm must be 3 finite values in mm")
        self._ctl.solve_ik(goal, yaw_rad, q_seed=self._ctl.q)  # unreachable: ValueError before moving
        lc = self.link_config
        here = self._ctl.T_world_tcp[:3, 3].copy()
        high = max(lc.safe_height_mm, float(here[2]), float(goal[2]))
        waypoints = [np.array([here[0], here[1], high]), np.array([goal[0], goal[1], high]), goal]
        deadline = time.monotonic() + lc.start_timeout_s
        self._held = False
        self._answer(self._msg)  # the tick's own message first: the controller waits for nothing
        for wp in waypoints:
            self._move_to(wp, yaw_rad, deadline)
        self.hold()
        if self._wire is not None:
            self._wire.reset()  # the start's contacts as edges from "touching nothing", as ArmSim.reset does
        return self._state(self._msg, False, False, False, self._ctl.manipulability())

    def _move_to(self, goal: np.ndarray, yaw_rad: float, deadline: float) -> None:
        lc = self.link_config
        last = self._msg
        assert last is not None
        while True:
            p_d = self._ctl.p_d
            err = goal - p_d
            dist = float(np.linalg.norm(err))
            measured = self._measured_tcp(self._msg)
            if dist < 1e-6 and float(np.linalg.norm(goal - measured)) <= lc.start_tolerance_mm \
                    and abs(math.remainder(tool_yaw(self._ctl.T_world_tcp) - yaw_rad, 2 * math.pi)) < 0.01:
                return
            if time.monotonic() > deadline:
                self.hold()
                raise ArmLinkError(f"the arm did not reach its start in {lc.start_timeout_s:g} s "
                                   f"(at {np.round(measured, 1).tolist()} mm)")
            msg = self.wait(lc.lost_after_s)
            if msg is None:
                self.mark_lost()
                raise ArmLinkError("the arm's controller fell silent during the move to the start")
            dt = max(((msg.tm_ms - last.tm_ms) % (1 << 32)) / 1000.0, 0.0) or ROBOT_CYCLE_S
            dt = min(dt, 5 * ROBOT_CYCLE_S)
            last = msg
            v = err / dt if dist <= lc.start_speed_mm_s * dt else err / dist * lc.start_speed_mm_s
            e_yaw = math.remainder(yaw_rad - self._ctl.yaw_d, 2 * math.pi)
            wz = float(np.clip(e_yaw / dt, -0.5, 0.5))
            self._ctl.step(v, wz, dt)
            self._answer(msg)

    def set_tool(self, tool: Literal["pin", "ring"]) -> None:
        """The tool the experimenter mounted: the kinematics' TCP moves to it; the joints stay."""
        if tool not in ("pin", "ring"):
            raise ValueError(f"tool must be 'pin' or 'ring', got {tool!r}")
        q = self._ctl.q
        if self.scene is not None:
            self.scene.command({"tool": tool})
        self._tool = tool
        self._ctl = DLSController(self.config, self.tools.T_flange_tcp(tool))
        self._ctl.set_q(q)
        self._w_held = None
        self._fk_key = None  # another tool: another TCP at the same joints

    def load_board(self, board: PegBoard | WireBoard, *, use_board_workspace: bool = True) -> None:
        """A real board is on the table already: its workspace box applies, and on the wire board the
        ring's end plates are found from the measured pose (the presses and the wire circuit are the
        board's own Mega's, STATION_BOARD_PORT)."""
        if self.scene is not None:
            self.scene.command({"board": "peg", "arrangement": board.arrangement_index} if isinstance(board, PegBoard)
                               else {"board": f"wire:{board.name}"})
        if use_board_workspace:
            self._workspace = board.workspace
        self._wire = (WireContacts(board=board, ring=self.tools.ring, config=self.config.contact)
                      if isinstance(board, WireBoard) else None)

    def close(self) -> None:
        self.link.close()
        if self.scene is not None:
            self.scene.close()

    def status(self) -> dict[str, object]:
        st = self.link.status()
        return {"kind": "egm", "connected": self.connected, "port": st.port, "received": st.received,
                "answered": st.answered, "skipped": st.skipped, "corrupt": st.corrupt, "clamped": st.clamped,
                "robot_lost": st.robot_lost, "lost": self.lost, "foreign": self.foreign,
                "controller": None if st.robot_addr is None else st.robot_addr[0], "last_error": st.last_error}

    def model_state(self) -> ArmState:
        """Where the model believes the arm is, for a view before the controller has spoken."""
        T = self._ctl.T_world_tcp
        return ArmState(q_rad=tuple(self._ctl.q.tolist()), qd_rad_s=(0.0,) * N_JOINTS,
                        tcp_mm=(float(T[0, 3]), float(T[1, 3]), float(T[2, 3])),
                        tcp_quat_xyzw=quat_xyzw_from_matrix(T[:3, :3]), tool_yaw_rad=tool_yaw(T[:3, :3]),
                        tcp_velocity_mm_s=(0.0, 0.0, 0.0), limited=False, singular=False,
                        outside_workspace=False, blocked=False, manipulability=self._ctl.manipulability(), events=())

    # --- state --------------------------------------------------------------------------------------
    def _measured_fk(self, q: np.ndarray) -> np.ndarray:
        """The world TCP pose at the measured joints (read only): solved once per joint reading, so once a
        message while the arm moves (the lead bound and the state both ask) and not at all while it stands."""
        key = q.tobytes()
        if key != self._fk_key:
            self._fk_T, _ = self._ctl.world_fk(q)
            self._fk_key = key
        return self._fk_T

    def _measured_tcp(self, msg: RobotState | None) -> np.ndarray:
        if msg is None:
            return self._ctl.T_world_tcp[:3, 3].copy()
        return self._measured_fk(np.asarray(msg.joints_rad, dtype=float))[:3, 3].copy()

    def _state(self, msg: RobotState, limited: bool, singular: bool, outside: bool, w: float, *,
               blocked: bool = False) -> ArmState:
        q = np.asarray(msg.joints_rad, dtype=float)
        T = self._measured_fk(q)
        tcp = T[:3, 3]
        vel = np.zeros(3)
        if self._prev_tcp is not None and msg.t_ns > self._prev_t_ns:
            vel = (tcp - self._prev_tcp) / ((msg.t_ns - self._prev_t_ns) / 1e9)
        self._prev_tcp, self._prev_t_ns = tcp.copy(), msg.t_ns
        events: tuple[SimEvent, ...] = () if self._wire is None else self._wire.update(T).events
        if self.scene is not None:
            events += tuple(self.scene.events())  # the virtual controller's wrong hits
        return ArmState(
            q_rad=tuple(q.tolist()), qd_rad_s=(0.0,) * N_JOINTS,
            tcp_mm=(float(tcp[0]), float(tcp[1]), float(tcp[2])),
            tcp_quat_xyzw=quat_xyzw_from_matrix(T[:3, :3]), tool_yaw_rad=tool_yaw(T[:3, :3]),
            tcp_velocity_mm_s=(float(vel[0]), float(vel[1]), float(vel[2])),
            limited=limited, singular=singular, outside_workspace=outside, blocked=blocked,
            manipulability=w, events=events,
        )
