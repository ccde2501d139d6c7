"""The simulated IRB120, position-controlled like the real robot: Cartesian velocity in, joint motion out.

Why this shape: the study drives the arm with a rate law (tool velocity), and the real IRB120 is a
position-controlled industrial arm, so there is no dynamics to simulate. Each control tick integrates the
command into a desired tool pose, solves damped least squares (DLS) for joint velocities, enforces the
joint speed and position limits of SPEC §2 and a workspace box, then places the robot in pybullet with
one ``resetJointStatesMultiDof`` call and asks the contact detector about the task board (one pybullet
query for the peg board, none for the wire). pybullet keeps the GIL during each call, so the tick does
as few calls as possible (measured in tests/benchmarks/bench_sim.py).

Threading: a pybullet DIRECT client is not thread-safe, so each ArmSim owns its client and refuses to be
used from any thread but the one that created it (``WrongThreadError``).

Frames: ``world`` is SPEC §3 (x right, y forward, z up) with the origin on the table under j1; the
robot's DH base is rotated about z by ``ArmConfig.base_yaw_rad`` (default 90°: the robot reaches
forward, away from the subject). The held tool orientation is "pointing down": tool z = -world z, and
the tool x axis (the ring's axis) is world x rotated by the tool yaw. Units: mm, rad, s.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Literal

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike

from app.sim.boards import Box, PegBoard, WireBoard, load_tools
from app.sim.contacts import ContactTracker, PegContacts, WireContacts
from app.sim.events import SimEvent
from app.sim.irb120 import N_JOINTS, ToolName, ToolSet
from app.sim.kinematics import (  # re-exported: the names callers have always imported from here
    Q_SEED,
    R_DOWN,
    ArmConfig,
    ArmState,
    DLSController,
    clip_to_workspace,
    tool_yaw,
)
from app.sim.scene import build_peg_board, load_robot
from app.transforms import quat_xyzw_from_matrix

logger = logging.getLogger(__name__)

# A placed arm's move is checked for contacts every this many mm of the TCP (under a cap's 1 mm margin
# past its travel), in at most this many steps a frame (200 mm: more than a frame at joint speed carries).
PLACE_STEP_MM = 0.5
_PLACE_MAX_STEPS = 400

__all__ = ["Q_SEED", "R_DOWN", "ArmConfig", "ArmSim", "ArmState", "DLSController", "WrongThreadError", "tool_yaw"]


class WrongThreadError(RuntimeError):
    """ArmSim (its pybullet client) was used from a thread other than the one that created it."""


class ArmSim:
    """The IRB120 in its own pybullet DIRECT client. Create and use it on one thread only."""

    def __init__(self, config: ArmConfig | None = None, *, tools: ToolSet | None = None,
                 tool: ToolName = "pin") -> None:
        self.config = config or ArmConfig()
        self._thread = threading.get_ident()
        self._held = False  # see hold()
        self._thread_name = threading.current_thread().name
        self.tools = tools or load_tools()
        self._client = p.connect(p.DIRECT)
        self._tool: ToolName = tool
        self._workspace = self.config.workspace
        self._board: PegBoard | WireBoard | None = None
        self._contacts = ContactTracker()
        self._normals: tuple[np.ndarray, ...] = ()
        self._outside_logged = False
        q = self._ctl_q_home(tool)
        self._robot = -1
        self._ctl = DLSController(self.config, self.tools.T_flange_tcp(tool))
        self._load_robot(tool)
        self._ctl.set_q(q)
        self._push_joints()
        self._closed = False

    # --------------------------------------------------------------------------------- plumbing
    def _check_thread(self) -> None:
        if threading.get_ident() != self._thread:
            raise WrongThreadError(
                f"ArmSim was created on thread {self._thread_name!r}; its pybullet client may only be used "
                f"there, not on {threading.current_thread().name!r}"
            )
        if getattr(self, "_closed", False):
            raise RuntimeError("ArmSim is closed")

    def _ctl_q_home(self, tool: ToolName) -> np.ndarray:
        tmp = DLSController(self.config, self.tools.T_flange_tcp(tool))
        return tmp.solve_ik(np.asarray(self.config.home_tcp_mm, dtype=float), 0.0)

    def _load_robot(self, tool: ToolName) -> None:
        if self._robot >= 0:
            p.removeBody(self._robot, physicsClientId=self._client)
        yaw = self.config.base_yaw_rad
        self._robot = load_robot(self._client, tool, base_orientation_xyzw=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))

    def _push_joints(self) -> None:
        p.resetJointStatesMultiDof(
            self._robot, list(range(N_JOINTS)), [[float(v)] for v in self._ctl.q], physicsClientId=self._client
        )

    @property
    def client_id(self) -> int:
        return self._client

    @property
    def robot_id(self) -> int:
        return self._robot

    @property
    def tool(self) -> ToolName:
        return self._tool

    @property
    def workspace(self) -> Box:
        return self._workspace

    @property
    def q(self) -> np.ndarray:
        return self._ctl.q.copy()

    @property
    def T_world_tcp(self) -> np.ndarray:
        return self._ctl.T_world_tcp.copy()

    @property
    def T_world_base(self) -> np.ndarray:
        """Pose of the robot's DH base (and URDF root) in the world: a yaw about z at the origin."""
        T = np.eye(4)
        T[:3, :3] = self._ctl.R_world_base
        return T

    # ----------------------------------------------------------------------------------- public
    def close(self) -> None:
        self._check_thread()
        p.disconnect(physicsClientId=self._client)
        self._closed = True

    def __enter__(self) -> ArmSim:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._closed:
            self.close()

    def set_tool(self, tool: Literal["pin", "ring"]) -> None:
        """Swap the tool: reloads the robot variant carrying it, keeps the joints, re-homes the TCP target."""
        self._check_thread()
        if tool not in ("pin", "ring"):
            raise ValueError(f"tool must be 'pin' or 'ring', got {tool!r}")
        q = self._ctl.q
        self._tool = tool
        self._ctl = DLSController(self.config, self.tools.T_flange_tcp(tool))
        self._load_robot(tool)
        self._ctl.set_q(q)
        self._push_joints()
        board = self._board
        if board is not None:
            self.load_board(board)

    def load_board(self, board: PegBoard | WireBoard, *, use_board_workspace: bool = True) -> None:
        """Put a task board in the scene (replacing the previous one) and start detecting its contacts."""
        self._check_thread()
        old = self._contacts.detector
        if isinstance(old, PegContacts):
            p.removeBody(old.body_id, physicsClientId=self._client)
        self._board = board
        if use_board_workspace:
            self._workspace = board.workspace
        if isinstance(board, PegBoard):
            body = build_peg_board(self._client, board)
            self._contacts.set(
                PegContacts(client=self._client, robot_id=self._robot, board=board, body=body,
                            pin=self.tools.pin, config=self.config.contact)
            )
        elif isinstance(board, WireBoard):
            self._contacts.set(WireContacts(board=board, ring=self.tools.ring, config=self.config.contact))
        else:
            raise TypeError(f"unknown board type {type(board).__name__}")
        self._normals = ()

    def reset(self, *, tcp_mm: ArrayLike | None = None, yaw_rad: float = 0.0, q: ArrayLike | None = None) -> ArmState:
        """Move the arm instantly: to joints ``q``, to a TCP pose (IK, tool down), or home.

        Contact state is cleared first; the returned state carries the contact events of the new pose.
        """
        self._check_thread()
        if q is not None:
            qa = np.asarray(q, dtype=float)
            if qa.shape != (N_JOINTS,) or not np.all(np.isfinite(qa)):
                raise ValueError("q must be 6 finite joint values in rad")
            self._ctl.set_q(qa)
        else:
            target = np.asarray(self.config.home_tcp_mm if tcp_mm is None else tcp_mm, dtype=float)
            if target.shape != (3,) or not np.all(np.isfinite(target)):
                raise ValueError("tcp_mm must be 3 finite values in mm")
            try:
                q_ik = self._ctl.solve_ik(target, yaw_rad, q_seed=self._ctl.q)
            except ValueError:  # the current branch may be stuck at a limit: retry from the nominal seed
                q_ik = self._ctl.solve_ik(target, yaw_rad)
            self._ctl.set_q(q_ik)
        self._push_joints()
        self._contacts.reset()
        self._normals = ()
        res = self._contacts.update(self._ctl.T_world_tcp)
        self._normals = res.blocking_normals if self.config.block_on_contact else ()
        # The events of the new pose, as edges from "touching nothing" (e.g. RingOnPlate a at a start).
        w = self._ctl.manipulability()
        singular = w < self.config.manipulability_threshold
        return self._state(np.zeros(N_JOINTS), np.zeros(3), False, singular, False, False, w, res.events)

    def place(self, q: ArrayLike, dt: float | None = None, *, solids: bool = True) -> ArmState:
        """Move the arm to joints ``q`` and find its contacts on the way, keeping the contact state.

        The joint-mode arm of the virtual EGM controller (app/sim/controller.py), whose motion the
        controller's own limits already shaped; ``step`` is the Cartesian rate law's. ``q`` is clipped
        to the SPEC §2 ranges (``limited`` says when that changed it); unlike ``reset`` the contacts go
        on from the previous pose, so the events are the edges of this move.

        With ``solids`` (and ``block_on_contact``), solids stop a placed arm as they stop a stepped one; without,
        the tool passes through them, each contact found and scored. The move is taken in
        steps of at most `PLACE_STEP_MM` of the TCP (a frame after a stall can carry a joint-speed jump
        of several mm, which would pass through a cap), each checked for contacts; where a step would go
        into a surface touched before it (a bottomed cap, a peg's side, the plate), its inward part is
        taken out and the rest (a slide along the surface) kept, and the joints are solved for that pose.
        The state is then ``blocked`` and its ``q_rad`` is not ``q``: the controller reports it as the
        measured joints. The desired pose follows, so a later ``step`` starts here. ``dt``, the seconds
        since the previous placement, gives the state's velocities."""
        self._check_thread()
        qa = np.asarray(q, dtype=float)
        if qa.shape != (N_JOINTS,) or not np.all(np.isfinite(qa)):
            raise ValueError("q must be 6 finite joint values in rad")
        q_before = self._ctl.q
        p_before = self._ctl.T_world_tcp[:3, 3].copy()
        self._ctl.set_q(qa)
        limited = not np.array_equal(self._ctl.q, qa)
        q_goal = self._ctl.q
        T_goal = self._ctl.T_world_tcp.copy()
        self._ctl.set_q(q_before)
        self._held = False
        events: list[SimEvent] = []
        blocked = False
        for _ in range(_PLACE_MAX_STEPS):
            q_c = self._ctl.q
            p_c = self._ctl.T_world_tcp[:3, 3]
            d = T_goal[:3, 3] - p_c
            cut = False
            for n in self._normals if solids else ():
                dn = float(d @ n)
                if dn < 0.0:
                    d = d - dn * n
                    cut = True
            dist = float(np.linalg.norm(d))
            last = dist <= PLACE_STEP_MM
            if not cut:  # free: on along the joints' own path toward the goal
                self._ctl.set_q(q_goal if last else q_c + (q_goal - q_c) * (PLACE_STEP_MM / dist))
            else:
                blocked = True
                if dist < 1e-6:
                    break  # pressed straight into the surface: the arm stays
                target = p_c + (d if last else d * (PLACE_STEP_MM / dist))
                try:
                    self._ctl.set_q(self._ctl.solve_ik(target, tool_yaw(T_goal[:3, :3]), q_seed=q_c,
                                                       iterations=50, tol_mm=1e-4))
                except ValueError:  # no joints for the slid pose: the arm stays where it was
                    break
            self._push_joints()
            res = self._contacts.update(self._ctl.T_world_tcp)
            self._normals = res.blocking_normals if self.config.block_on_contact else ()
            events.extend(res.events)
            if last:
                break
        rate = 1.0 / dt if dt is not None and dt > 0 and math.isfinite(dt) else 0.0
        qd = (self._ctl.q - q_before) * rate
        vel = (self._ctl.T_world_tcp[:3, 3] - p_before) * rate
        w = self._ctl.manipulability()
        singular = w < self.config.manipulability_threshold
        outside = not self._workspace.contains(self._ctl.T_world_tcp[:3, 3])
        return self._state(qd, vel, limited, singular, outside, blocked, w, tuple(events))

    def hold(self) -> None:
        """Stop where the arm is: the desired pose, which may run up to ``max_tracking_error_mm`` ahead of
        a limited or blocked arm, is put at the arm's pose, and zero-command steps leave the joints as they
        are (the tool's small tilt that the feedback would straighten included) until a command moves it.
        The loop calls it on every tick the safety gate holds the output at zero."""
        self._check_thread()
        self._ctl.hold()
        self._held = True  # until a command that is not zero

    def step(self, cmd: ArrayLike, dt: float) -> ArmState:
        """One control tick: ``cmd`` = (vx, vy, vz mm/s, wz rad/s) in the world frame, ``dt`` seconds."""
        self._check_thread()
        c = np.asarray(cmd, dtype=float)
        if c.shape != (4,) or not math.isfinite(float(c.sum())):
            raise ValueError(f"cmd must be 4 finite values (vx, vy, vz mm/s, wz rad/s), got {cmd!r}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        v = c[:3].copy()
        blocked = False
        for n in self._normals:  # contacts found last tick: no motion into the solid
            vn = float(v @ n)
            if vn < 0.0:
                v -= vn * n
                blocked = True
        outside = self._clip_to_workspace(v, dt)
        p_before = self._ctl.T_world_tcp[:3, 3].copy()
        if self._held and not c.any():  # held and still told to stay: the joints do not move at all
            qd, limited = np.zeros(N_JOINTS), False
            w = self._ctl.manipulability()
            singular = w < self.config.manipulability_threshold
        else:
            self._held = False
            qd, limited, singular, w = self._ctl.step(v, float(c[3]), dt)
        self._push_joints()
        res = self._contacts.update(self._ctl.T_world_tcp)
        self._normals = res.blocking_normals if self.config.block_on_contact else ()
        vel = (self._ctl.T_world_tcp[:3, 3] - p_before) / dt
        return self._state(qd, vel, limited, singular, outside, blocked, w, res.events)

    # ---------------------------------------------------------------------------------- helpers
    def _clip_to_workspace(self, v: np.ndarray, dt: float) -> bool:
        """Zero the velocity components that would take the desired TCP out of the box (in place)."""
        outside = clip_to_workspace(v, self._ctl.p_d, self._workspace, dt)
        pd = self._ctl.p_d
        if outside:
            if not self._outside_logged:
                logger.info("workspace boundary reached at %s mm: outward command zeroed", [round(x, 1) for x in pd])
                self._outside_logged = True
        else:
            self._outside_logged = False
        return outside

    def _state(self, qd: np.ndarray, vel: np.ndarray, limited: bool, singular: bool, outside: bool,
               blocked: bool, w: float, events: tuple[SimEvent, ...]) -> ArmState:
        T = self._ctl.T_world_tcp
        return ArmState(
            q_rad=tuple(self._ctl.q.tolist()),
            qd_rad_s=tuple(qd.tolist()),
            tcp_mm=(float(T[0, 3]), float(T[1, 3]), float(T[2, 3])),
            tcp_quat_xyzw=quat_xyzw_from_matrix(T[:3, :3]),
            tool_yaw_rad=tool_yaw(T[:3, :3]),
            tcp_velocity_mm_s=(float(vel[0]), float(vel[1]), float(vel[2])),
            limited=limited,
            singular=singular,
            outside_workspace=outside,
            blocked=blocked,
            manipulability=w,
            events=events,
        )
