"""The arm's kinematic controller without a scene: configuration, state, damped least squares, limits.

Why a module of its own: two arms share it. `app.sim.arm.ArmSim` puts the result in pybullet and asks
it about contacts; `app.control.egm_arm.EgmArm` sends it to a real or virtual IRC5 as an EGM joint
target and must not import pybullet (the control process of a station on a real arm never loads the
simulation). Everything here is numpy. Frames and units are those of `app.sim.arm`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from app.sim.boards import Box
from app.sim.events import SimEvent
from app.sim.irb120 import JOINT_LOWER_RAD, JOINT_SPEED_RAD_S, JOINT_UPPER_RAD, N_JOINTS, fk_and_jacobian
from app.transforms import orientation_error, rot_z


@dataclass(frozen=True, slots=True)
class ContactConfig:
    """Thresholds of contact classification."""

    touch_mm: float = 0.0  # a surface distance <= this is a contact
    release_mm: float = 0.2  # a contact ends only beyond this distance (no chatter when resting on it)
    # Bullet reports a contact ~1 µm before the surfaces meet, and that contact's blocking normal stops
    # the tool there: a tip this close above a cap top is on it, or a slow descent would never press
    settle_mm: float = 0.01
    side_normal_max_z: float = 0.7  # a button-cap contact whose normal has |z| below this hits its side
    ring_samples: int = 64  # points on the ring's centre circle
    query_distance_mm: float = 1.0  # pybullet closest-point search radius (>= release_mm)



R_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z down, tool x = world x: the held orientation at yaw 0
# A tool-down, elbow-up configuration in front of the robot; IK seeds start here.
Q_SEED = np.array([0.0, 0.1, 0.35, 0.0, 1.12, -math.pi / 2])


@dataclass(frozen=True, slots=True)
class ArmConfig:
    """Controller and scene options; each default says why."""

    control_rate_hz: float = 1000.0  # SPEC §8: 1 kHz tick (dVRK); step() takes dt explicitly
    base_yaw_rad: float = math.pi / 2  # robot reach along world +y: the subject's forward is the robot's
    workspace: Box = Box((-250.0, 200.0, -2.0), (250.0, 560.0, 400.0))  # TCP box; boards bring tighter ones
    home_tcp_mm: tuple[float, float, float] = (0.0, 400.0, 200.0)  # above the boards, well inside reach
    position_gain_per_s: float = 40.0  # pulls the TCP back onto the integrated command (drift, clamping)
    orientation_gain_per_s: float = 40.0  # keeps the tool pointing down
    max_tracking_error_mm: float = 1.0  # anti-windup: the desired pose never runs further ahead
    max_tracking_error_rad: float = 0.02  # the same for the tool yaw
    length_scale_mm: float = 300.0  # makes mm/rad and rad/rad Jacobian rows comparable for DLS
    manipulability_threshold: float = 0.02  # |det J_scaled| below this turns damping on (0.5-1 over the boards)
    damping_max: float = 0.08  # DLS lambda at a singularity, in the scaled units
    joint_margin_rad: float = math.radians(0.2)  # joints stop this short of the SPEC limits
    speed_fraction: float = 1.0  # of the SPEC §2 joint speeds
    block_on_contact: bool = True  # position-controlled arm: solids stop the tool instead of letting it pass
    contact: ContactConfig = field(default_factory=ContactConfig)


@dataclass(frozen=True, slots=True)
class ArmState:
    """The result of one tick (world frame, mm, rad)."""

    q_rad: tuple[float, ...]
    qd_rad_s: tuple[float, ...]
    tcp_mm: tuple[float, float, float]
    tcp_quat_xyzw: tuple[float, float, float, float]
    tool_yaw_rad: float
    tcp_velocity_mm_s: tuple[float, float, float]
    limited: bool  # a joint position or speed limit shaped this tick's motion
    singular: bool  # manipulability low: DLS damping active
    outside_workspace: bool  # the command pushed out of the workspace box; that component was zeroed
    blocked: bool  # a contact removed the velocity component pushing into a solid
    manipulability: float
    events: tuple[SimEvent, ...]


def _rot_z_down(a: float) -> np.ndarray:
    """Rz(a) @ R_DOWN without the matrix product: tool z down, tool x at yaw a."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def tool_yaw(R_world_tcp: np.ndarray) -> float:
    """Yaw of the tool x axis about world z (0 = tool x along world x); accepts R or a 4x4 T."""
    return math.atan2(R_world_tcp[1, 0], R_world_tcp[0, 0])


class DLSController:
    """The numpy-only part of a tick: FK, Jacobian, damped least squares, limits. No pybullet.

    Kept separate so the benchmark can compare a full ArmSim tick against this plain step, and so the
    controller can be reasoned about without a scene.
    """

    def __init__(self, config: ArmConfig, T_flange_tcp: np.ndarray) -> None:
        self.config = config
        self.T_flange_tcp = T_flange_tcp
        yaw = config.base_yaw_rad
        self.R_world_base = rot_z(yaw)
        self._W = np.array([1 / config.length_scale_mm] * 3 + [1.0] * 3)
        self._lo = JOINT_LOWER_RAD + config.joint_margin_rad
        self._hi = JOINT_UPPER_RAD - config.joint_margin_rad
        self._vmax = JOINT_SPEED_RAD_S * config.speed_fraction
        self._inv_vmax = 1.0 / self._vmax
        self.q = Q_SEED.copy()
        self.p_d = np.zeros(3)
        self.yaw_d = 0.0
        self._T = np.eye(4)
        self._J = np.zeros((6, N_JOINTS))
        self.set_q(self.q)

    # --- kinematics in the world frame
    def world_fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return fk_and_jacobian(q, self.T_flange_tcp, R_world_base=self.R_world_base)

    @property
    def T_world_tcp(self) -> np.ndarray:
        return self._T

    def set_q(self, q: np.ndarray) -> None:
        """Place the arm at ``q`` and make the current pose the desired one."""
        self.q = np.clip(np.asarray(q, dtype=float), JOINT_LOWER_RAD, JOINT_UPPER_RAD)
        self._T, self._J = self.world_fk(self.q)
        self.hold()

    def follow(self, q: np.ndarray) -> None:
        """Put the joints at ``q`` and keep the desired pose (the arm was held back short of it)."""
        self.q = np.clip(np.asarray(q, dtype=float), JOINT_LOWER_RAD, JOINT_UPPER_RAD)
        self._T, self._J = self.world_fk(self.q)

    def hold(self) -> None:
        """Make the current pose the desired one: the feedback has nothing left to close, so a zero
        command leaves the joints exactly where they are (a stop must not finish a lagging move)."""
        self.p_d = self._T[:3, 3].copy()
        self.yaw_d = tool_yaw(self._T[:3, :3])

    def manipulability(self) -> float:
        """|det| of the scaled Jacobian at the current joints (0 at a singularity; ~1 mid-workspace)."""
        return abs(float(np.linalg.det(self._W[:, None] * self._J)))

    def _dls(self, J: np.ndarray, twist: np.ndarray, free: np.ndarray | None) -> tuple[np.ndarray, float]:
        """qd = Js^T (Js Js^T + lambda^2 I)^-1 xs with lambda from the manipulability w = |det Js|.

        Cholesky through LAPACK: the factor of Js Js^T gives w for free (det = prod(diag L)^2), and the
        two direct calls cost ~2 µs where np.linalg.solve + det cost ~10 µs in numpy's wrappers.
        """
        Js = self._W[:, None] * J
        if free is not None:
            Js = Js * free[None, :]
        xs = self._W * twist
        A = Js @ Js.T
        cfg = self.config
        L, info = dpotrf(A, lower=1, clean=0)
        w = float(np.prod(np.diag(L))) if info == 0 else 0.0
        if w < cfg.manipulability_threshold:
            lam2 = cfg.damping_max**2 * (1.0 - (w / cfg.manipulability_threshold) ** 2)
            # A tiny floor keeps the factorisation defined when locked joints make Js rank-deficient.
            L, info = dpotrf(A + (lam2 + 1e-9) * np.eye(6), lower=1, clean=0)
            if info != 0:  # cannot happen for a damped SPD matrix; stay put rather than move wildly
                return np.zeros(N_JOINTS), 0.0
        y, _ = dpotrs(L, xs, lower=1)
        return Js.T @ y, w

    def step(self, v_world: np.ndarray, wz: float, dt: float) -> tuple[np.ndarray, bool, bool, float]:
        """Advance the desired pose by (v, wz) and move the joints; returns (qd, limited, singular, w)."""
        cfg = self.config
        T, J = self._T, self._J
        # Feedback on the error at the start of the tick; the feed-forward (v, wz) covers this tick's
        # advance of the desired pose (using the advanced pose here would count the advance twice).
        e_p = self.p_d - T[:3, 3]
        e_o = orientation_error(T[:3, :3], _rot_z_down(self.yaw_d))
        self.p_d = self.p_d + v_world * dt
        self.yaw_d = self.yaw_d + wz * dt
        kp, ko = cfg.position_gain_per_s, cfg.orientation_gain_per_s
        twist = np.array([
            v_world[0] + kp * e_p[0], v_world[1] + kp * e_p[1], v_world[2] + kp * e_p[2],
            ko * e_o[0], ko * e_o[1], wz + ko * e_o[2],
        ])
        qd, w = self._dls(J, twist, None)
        limited = False
        # Joints that would cross their limit this tick, moving outward, are locked and the rest re-solved.
        free = None
        for _ in range(2):
            q_next = self.q + qd * dt
            out = ((q_next > self._hi) & (qd > 0)) | ((q_next < self._lo) & (qd < 0))
            if not out.any():
                break
            limited = True
            free = np.ones(N_JOINTS) if free is None else free
            free[out] = 0.0
            qd, _ = self._dls(J, twist, free)
            qd = qd * free
        # Uniform scaling keeps the direction of motion while no joint exceeds its speed.
        ratio = float(np.max(np.abs(qd) * self._inv_vmax))
        if ratio > 1.0:
            qd = qd / ratio
            limited = True
        q_free = self.q + qd * dt
        q_new = np.minimum(np.maximum(q_free, self._lo), self._hi)
        if not np.array_equal(q_new, q_free):
            limited = True
            qd = (q_new - self.q) / dt
        self.q = q_new
        self._T, self._J = self.world_fk(q_new)
        # Anti-windup: when limits or blocking hold the arm back, the desired pose waits for it.
        T = self._T
        ex, ey, ez = self.p_d[0] - T[0, 3], self.p_d[1] - T[1, 3], self.p_d[2] - T[2, 3]
        n_err = math.sqrt(ex * ex + ey * ey + ez * ez)
        if n_err > cfg.max_tracking_error_mm:
            k = cfg.max_tracking_error_mm / n_err
            self.p_d = np.array([T[0, 3] + ex * k, T[1, 3] + ey * k, T[2, 3] + ez * k])
        yaw = tool_yaw(T)
        e_yaw = math.remainder(self.yaw_d - yaw, 2 * math.pi)
        if abs(e_yaw) > cfg.max_tracking_error_rad:
            self.yaw_d = yaw + math.copysign(cfg.max_tracking_error_rad, e_yaw)
        return qd, limited, w < cfg.manipulability_threshold, w

    def solve_ik(self, tcp_mm: np.ndarray, yaw_rad: float, *, q_seed: np.ndarray | None = None,
                 iterations: int = 400, tol_mm: float = 1e-4) -> np.ndarray:
        """Joint values putting the TCP at ``tcp_mm`` pointing down with ``yaw_rad`` (iterated DLS).

        Raises ValueError if the pose is unreachable within joint limits.
        """
        q = (Q_SEED if q_seed is None else np.asarray(q_seed, dtype=float)).copy()
        R_d = rot_z(yaw_rad) @ R_DOWN
        for _ in range(iterations):
            T, J = self.world_fk(q)
            e = np.concatenate([tcp_mm - T[:3, 3], orientation_error(T[:3, :3], R_d)])
            if np.linalg.norm(e[:3]) < tol_mm and np.linalg.norm(e[3:]) < 1e-6:
                return q
            Js = self._W[:, None] * J
            dq = Js.T @ np.linalg.solve(Js @ Js.T + 1e-6 * np.eye(6), self._W * e)
            q = np.clip(q + dq, self._lo, self._hi)
        raise ValueError(f"pose {np.round(tcp_mm, 2).tolist()} mm, yaw {yaw_rad:.3f} rad not reachable")


def clip_to_workspace(v: np.ndarray, p_d: np.ndarray, box: Box, dt: float) -> bool:
    """Zero the components of ``v`` that would take the desired TCP ``p_d`` out of ``box`` this tick (in
    place; a component is cut to stop exactly at the wall). True when that changed ``v``."""
    pd = p_d.tolist()
    outside = False
    for i in range(3):  # three floats: plain Python beats six small numpy calls here
        vi = float(v[i])
        if vi > 0.0 and pd[i] + vi * dt > box.hi[i]:
            # Stop exactly at the wall (never negative: a target past the wall is not pushed further).
            v[i] = max(0.0, (box.hi[i] - pd[i]) / dt)
            outside = True
        elif vi < 0.0 and pd[i] + vi * dt < box.lo[i]:
            v[i] = min(0.0, (box.lo[i] - pd[i]) / dt)
            outside = True
    return outside
