"""The station's side of ABB Externally Guided Motion (EGM): one UDP socket, one answer per robot message.

Why the station is the *sensor*: on an IRC5 the RAPID program opens EGM (EGMSetupUC, EGMActJoint,
EGMRunJoint) and the controller then sends an ``EgmRobot`` message every 4 ms to a configured address
and port (6510 by default); whoever listens there is EGM's "sensor" and answers each message with one
``EgmSensor`` carrying the next target. The controller keeps the clock; the station never sends on its
own, it answers (SPEC §2, §8).

Why joint mode (EGMActJoint, ``planned.joints`` in degrees) rather than pose mode (EGMActPose,
``planned.cartesian``): the station already solves the arm's inverse kinematics and holds joint
targets, so a joint target is what it has; the SPEC §2 joint and speed limits are limits on joints,
and in joint mode the station enforces them (`clamp_target`) on the very numbers the controller
receives, instead of trusting the controller's own IK near a limit or a singularity. Joint mode also
needs no agreement with the RAPID side on a tool, a work object and a correction frame, which pose mode
interprets ``planned.cartesian`` in; EGMActJoint on an IRB120 takes the six axis angles as they are.

Why our own socket loop around abb-robot-client's generated ``egm_pb2`` and not its ``EGM`` class: every
byte is still encoded and decoded by the maintained protobuf module, but the class waits with
``select`` on a blocking socket the caller cannot add to its own poller, keeps neither the receive time
nor (across calls) the sender's address, lets a corrupt datagram raise out of ``ParseFromString``,
reads one datagram per call (an old one when several are queued), and raises the sensor's seqno by two
per message. The loop clocked by the arm needs a descriptor to wait on beside the pedal's, the newest
message with its receive time, and counters of what was skipped, corrupt or lost.

The robot's side of the same messages (`encode_robot`, `decode_sensor`) is here too, for the virtual
controller (app/sim/controller.py, rules in hardware/arm/irc5.py): one module knows egm.proto's fields.

Units: radians and rad/s in the API, degrees and °/s on the wire (EGM's joint units), millimetres for
positions. One thread uses a link (the control loop); nothing here takes a lock.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import Any

import numpy as np
from abb_robot_client._egm_protobuf import egm_pb2
from google.protobuf.message import DecodeError
from numpy.typing import ArrayLike, NDArray

from hardware.arm.limits import JOINT_SPEED_RAD_S, N_JOINTS, clamp_target

log = logging.getLogger(__name__)

DEFAULT_PORT = 6510  # the port of the IRC5's UDPUC examples and of abb-robot-client
ROBOT_CYCLE_S = 0.004  # an IRC5 sends EgmRobot every 4 ms
SEQNO_MOD = 1 << 32  # header seqno and tm are uint32 on the wire
MAX_GAP = 1000  # a forward seqno jump past this (4 s of messages) is a new EGM session, not a loss
MAX_DATAGRAM = 65536

# the enum values of egm.proto, named once (egm_pb2 is generated code without type information)
MSGTYPE_DATA: int = egm_pb2.EgmHeader.MSGTYPE_DATA
MSGTYPE_CORRECTION: int = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
MOTORS_UNDEFINED: int = egm_pb2.EgmMotorState.MOTORS_UNDEFINED
MOTORS_ON: int = egm_pb2.EgmMotorState.MOTORS_ON
MOTORS_OFF: int = egm_pb2.EgmMotorState.MOTORS_OFF
RAPID_UNDEFINED: int = egm_pb2.EgmRapidCtrlExecState.RAPID_UNDEFINED
RAPID_STOPPED: int = egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED
RAPID_RUNNING: int = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
EGM_UNDEFINED: int = egm_pb2.EgmMCIState.MCI_UNDEFINED  # "MCI", the motion correction interface, is EGM
EGM_ERROR: int = egm_pb2.EgmMCIState.MCI_ERROR
EGM_STOPPED: int = egm_pb2.EgmMCIState.MCI_STOPPED
EGM_RUNNING: int = egm_pb2.EgmMCIState.MCI_RUNNING

Address = tuple[str, int]


class EgmDecodeError(ValueError):
    """A datagram that is not a usable EgmRobot message (unparseable, incomplete, or not six joints)."""


@dataclass(frozen=True, slots=True)
class Pose:
    """The flange or TCP pose the controller reports, in the frame the RAPID side set up."""

    pos_mm: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]  # EGM's u0..u3


@dataclass(frozen=True, slots=True)
class RobotState:
    """One EgmRobot message as the station read it.

    ``seqno`` and ``tm_ms`` are the controller's header (its own message counter and milliseconds);
    ``t_ns`` is the station's ``time.monotonic_ns()`` when the datagram was read; ``addr`` is where the
    message came from and so where its answer goes. The states are the raw egm.proto enum values
    (``MOTORS_ON``, ``RAPID_RUNNING``, ``EGM_RUNNING`` above); the properties read them.
    """

    seqno: int
    tm_ms: int
    joints_rad: tuple[float, ...]  # feedBack.joints, six
    pose: Pose | None  # feedBack.cartesian, when the controller sends it
    planned_joints_rad: tuple[float, ...] | None  # planned.joints: what the controller is moving to
    feedback_time_us: int | None  # feedBack.time (EgmClock), when sent
    motor_state: int
    rapid_state: int
    egm_state: int
    t_ns: int
    addr: Address

    @property
    def motors_on(self) -> bool:
        return self.motor_state == MOTORS_ON

    @property
    def rapid_running(self) -> bool:
        return self.rapid_state == RAPID_RUNNING

    @property
    def egm_running(self) -> bool:
        return self.egm_state == EGM_RUNNING


def _pose(msg: Any) -> Pose | None:
    """An EgmPose's position and quaternion, or None when either is missing."""
    if not (msg.HasField("pos") and msg.HasField("orient")):
        return None
    p, q = msg.pos, msg.orient
    return Pose((p.x, p.y, p.z), (q.u0, q.u1, q.u2, q.u3))


def _joints_rad(values_deg: Sequence[float], what: str) -> tuple[float, ...]:
    if len(values_deg) != N_JOINTS:
        raise EgmDecodeError(f"{what}: {len(values_deg)} joints, the IRB120 has {N_JOINTS}")
    if not all(math.isfinite(v) for v in values_deg):
        raise EgmDecodeError(f"{what}: a joint is not finite: {list(values_deg)}")
    return tuple(math.radians(v) for v in values_deg)


def _parse(msg: Any, data: bytes, name: str) -> Any:
    """``data`` parsed into the empty message ``msg``, with its required fields and a header seqno, or
    `EgmDecodeError` (egm.proto is proto2: upb parses a message missing a required field silently)."""
    try:
        msg.ParseFromString(data)
    except DecodeError as exc:
        raise EgmDecodeError(f"not an {name} message ({len(data)} bytes): {exc}") from None
    if not msg.IsInitialized():
        raise EgmDecodeError(f"required fields missing: {', '.join(msg.FindInitializationErrors())}")
    if not (msg.HasField("header") and msg.header.HasField("seqno")):
        raise EgmDecodeError("no header seqno")
    return msg


def decode_robot(data: bytes, *, t_ns: int = 0, addr: Address = ("", 0)) -> RobotState:
    """Parse one EgmRobot datagram; raises `EgmDecodeError` for anything the station cannot use.

    Usable means: it parses, its required fields are set (egm.proto is proto2, and upb parses a message
    with a required field missing without complaint), it has a header seqno, and feedBack carries six
    finite joints. An empty datagram parses as an empty message, so it fails the last two."""
    msg = _parse(egm_pb2.EgmRobot(), data, "EgmRobot")
    if not (msg.HasField("feedBack") and msg.feedBack.HasField("joints")):
        raise EgmDecodeError("no feedBack joints")
    fb = msg.feedBack
    planned = None
    if msg.HasField("planned") and msg.planned.HasField("joints") and len(msg.planned.joints.joints):
        planned = _joints_rad(msg.planned.joints.joints, "planned.joints")
    feedback_time_us = None
    if fb.HasField("time"):
        feedback_time_us = int(fb.time.sec) * 1_000_000 + int(fb.time.usec)
    return RobotState(
        seqno=int(msg.header.seqno),
        tm_ms=int(msg.header.tm),
        joints_rad=_joints_rad(fb.joints.joints, "feedBack.joints"),
        pose=_pose(fb.cartesian) if fb.HasField("cartesian") else None,
        planned_joints_rad=planned,
        feedback_time_us=feedback_time_us,
        motor_state=int(msg.motorState.state) if msg.HasField("motorState") else MOTORS_UNDEFINED,
        rapid_state=int(msg.rapidExecState.state) if msg.HasField("rapidExecState") else RAPID_UNDEFINED,
        egm_state=int(msg.mciState.state) if msg.HasField("mciState") else EGM_UNDEFINED,
        t_ns=t_ns,
        addr=addr,
    )


def encode_sensor(*, seqno: int, tm_ms: int, joints_rad: ArrayLike, speed_rad_s: ArrayLike | None = None) -> bytes:
    """One EgmSensor joint target: header (seqno, tm, MSGTYPE_CORRECTION), planned joints, speedRef."""
    msg = egm_pb2.EgmSensor()
    msg.header.seqno = seqno % SEQNO_MOD
    msg.header.tm = tm_ms % SEQNO_MOD
    msg.header.mtype = MSGTYPE_CORRECTION
    msg.planned.joints.joints.extend(np.degrees(np.asarray(joints_rad, dtype=np.float64)).tolist())
    if speed_rad_s is not None:
        msg.speedRef.joints.joints.extend(np.degrees(np.asarray(speed_rad_s, dtype=np.float64)).tolist())
    data: bytes = msg.SerializeToString()
    return data



# --- the robot's side of the same messages (the virtual controller, app/sim/controller.py) --------------
@dataclass(frozen=True, slots=True)
class SensorTarget:
    """One EgmSensor answer as a controller reads it: the sensor's header and its joint target."""

    seqno: int
    tm_ms: int
    mtype: int
    joints_rad: tuple[float, ...]  # planned.joints, six
    speed_rad_s: tuple[float, ...] | None  # speedRef.joints, when sent


def encode_robot(
    *,
    seqno: int,
    tm_ms: int,
    joints_rad: ArrayLike,
    planned_rad: ArrayLike | None = None,
    pose: Pose | None = None,
    time_us: int | None = None,
    motor_state: int = MOTORS_ON,
    rapid_state: int = RAPID_RUNNING,
    egm_state: int = EGM_RUNNING,
    convergence_met: bool = False,
) -> bytes:
    """One EgmRobot message as an IRC5 fills it: header (seqno, tm, MSGTYPE_DATA), feedBack joints in
    degrees (and the flange pose and the controller's clock when given), planned joints, the motor, RAPID
    and EGM (``mciState``) states. What `decode_robot` reads back."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno % SEQNO_MOD
    msg.header.tm = tm_ms % SEQNO_MOD
    msg.header.mtype = MSGTYPE_DATA
    fb = msg.feedBack
    fb.joints.joints.extend(np.degrees(np.asarray(joints_rad, dtype=np.float64)).tolist())
    if pose is not None:
        fb.cartesian.pos.x, fb.cartesian.pos.y, fb.cartesian.pos.z = pose.pos_mm
        o = fb.cartesian.orient
        o.u0, o.u1, o.u2, o.u3 = pose.quat_wxyz
    if time_us is not None:
        fb.time.sec, fb.time.usec = divmod(int(time_us), 1_000_000)
    if planned_rad is not None:
        msg.planned.joints.joints.extend(np.degrees(np.asarray(planned_rad, dtype=np.float64)).tolist())
    msg.motorState.state = motor_state
    msg.rapidExecState.state = rapid_state
    msg.mciState.state = egm_state
    msg.mciConvergenceMet = convergence_met
    data: bytes = msg.SerializeToString()
    return data


def decode_sensor(data: bytes) -> SensorTarget:
    """Parse one EgmSensor datagram; raises `EgmDecodeError` for anything a controller cannot follow.

    Usable means: it parses with its required fields, has a header seqno, and ``planned.joints`` carries
    six finite joints (a joint-mode target: this station's answers are never pose targets). A speedRef
    that is not six finite values is dropped, not fatal: the target alone is enough to follow."""
    msg = _parse(egm_pb2.EgmSensor(), data, "EgmSensor")
    if not (msg.HasField("planned") and msg.planned.HasField("joints")):
        raise EgmDecodeError("no planned joints (not a joint-mode target)")
    joints = _joints_rad(msg.planned.joints.joints, "planned.joints")
    speed = None
    if msg.HasField("speedRef") and msg.speedRef.HasField("joints"):
        try:
            speed = _joints_rad(msg.speedRef.joints.joints, "speedRef.joints")
        except EgmDecodeError:
            speed = None
    return SensorTarget(seqno=int(msg.header.seqno), tm_ms=int(msg.header.tm), mtype=int(msg.header.mtype),
                        joints_rad=joints, speed_rad_s=speed)

@dataclass
class SeqnoGaps:
    """The controller's header seqno, followed message by message: what went missing on the way.

    A forward step of one is normal; a forward step of n (up to `MAX_GAP`) means n − 1 messages were
    lost. A repeat, a step backwards or a jump past `MAX_GAP` is a new EGM session on the controller (or
    a reordered datagram): counted in ``restarts``, not as losses, and followed from there."""

    last: int | None = None
    lost: int = 0  # messages missing, summed
    gaps: int = 0  # how many times some went missing
    last_gap: int = 0  # messages missing before the latest gap
    restarts: int = 0

    def see(self, seqno: int) -> int:
        """Account for one received seqno; returns how many messages went missing just before it."""
        prev, self.last = self.last, seqno
        if prev is None:
            return 0
        step = (seqno - prev) % SEQNO_MOD
        if step == 1:
            return 0
        if step == 0 or step > MAX_GAP:
            self.restarts += 1
            return 0
        missing = step - 1
        self.lost += missing
        self.gaps += 1
        self.last_gap = missing
        return missing


@dataclass(frozen=True, slots=True)
class EgmLinkStatus:
    """What the station shows of its EGM link; every field a count since the link opened unless named."""

    port: int
    received: int  # usable EgmRobot messages read (skipped ones included)
    answered: int  # EgmSensor messages sent
    skipped: int  # messages read but superseded by a newer one in the same read: never answered
    corrupt: int  # datagrams that were not a usable EgmRobot message: counted and dropped
    socket_errors: int  # failed reads and sends (a refused port after the robot went away, a full buffer)
    clamped: int  # answers whose target the joint or speed limits changed
    robot_lost: int  # controller messages missing by its seqno, summed
    robot_gaps: int  # how many times the controller's seqno skipped
    robot_last_gap: int  # messages missing at the latest skip
    robot_restarts: int  # the controller's seqno went back or jumped: a new EGM session
    last_robot_seqno: int | None
    robot_addr: Address | None
    last_error: str | None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


class EgmSensorLink:
    """The station's EGM socket: `receive` the newest robot message, `answer` it with one joint target.

    Typical use, the loop clocked by the arm::

        with EgmSensorLink(port=6510) as link:
            while running:
                state = link.receive(timeout_s=0.1)
                if state is None:
                    ...  # the controller is silent: a lost arm after 100 ms (SPEC §9)
                    continue
                link.answer(state, target_rad)

    Every target goes through `clamp_target` from the previous target sent (the robot's feedback
    before the first): the controller is never told to leave a joint's range or to move a joint faster
    than its SPEC §2 speed. The time allowed for that step is the controller's own clock, ``tm_ms``
    between the two messages answered (the station's receive times if the controller's does not move),
    at most ``max_dt_s``: after a silence the target resumes at speed from where it was, it does not
    jump. A new EGM session (the controller's seqno restarts) starts again from the robot's feedback.
    """

    def __init__(
        self,
        port: int = DEFAULT_PORT,
        host: str = "0.0.0.0",
        *,
        max_dt_s: float = 5 * ROBOT_CYCLE_S,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.max_dt_s = max_dt_s
        self._clock_ns = clock_ns
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self.host = host
        self.port: int = sock.getsockname()[1]  # the bound port (port=0 picks a free one)
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)
        self._closed = False
        self._t0_ns = clock_ns()
        self._seqno = 0  # the sensor's own, raised by one per answer
        self._gaps = SeqnoGaps()
        self._received = self._answered = self._skipped = self._corrupt = 0
        self._socket_errors = self._clamped = 0
        self._last_error: str | None = None
        self._robot_addr: Address | None = None
        # the previous answer: its target and the robot message it answered (for the speed step)
        self._prev_target: NDArray[np.float64] | None = None
        self._prev_tm_ms = 0
        self._prev_t_ns = 0

    # --- lifecycle -------------------------------------------------------------------------------
    def fileno(self) -> int:
        """The socket's descriptor, non-blocking, to wait on with select/poll beside other devices."""
        return self._sock.fileno()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._sock.close()

    def __enter__(self) -> EgmSensorLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- robot messages --------------------------------------------------------------------------
    def receive(self, timeout_s: float = 0.0) -> RobotState | None:
        """The newest usable robot message, waiting up to ``timeout_s`` for one; None if none came.

        Reads every datagram queued: each usable one is counted and its seqno followed, all but the
        newest are counted as skipped (a loop that fell behind answers the present, not the past), and
        a corrupt one is counted and dropped without raising. Only corrupt datagrams: keeps waiting.
        A closed link receives nothing."""
        if self._closed:
            return None
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            state = self._drain()
            if state is not None:
                return state
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or self._closed:
                return None
            if not self._poll.poll(max(1, math.ceil(remaining * 1000.0))):
                return None

    def _drain(self) -> RobotState | None:
        newest: RobotState | None = None
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return newest
            except ConnectionRefusedError as exc:
                # an earlier answer met a closed port (ICMP): reported once, the socket is still good
                self._socket_error(f"read: {exc}")
                continue
            except OSError as exc:
                self._socket_error(f"read: {exc}")
                return newest
            t_ns = self._clock_ns()
            try:
                state = decode_robot(data, t_ns=t_ns, addr=(str(addr[0]), int(addr[1])))
            except EgmDecodeError as exc:
                self._corrupt += 1
                self._last_error = f"corrupt datagram from {addr[0]}:{addr[1]}: {exc}"
                log.debug("%s", self._last_error)
                continue
            self._received += 1
            restarts = self._gaps.restarts
            if self._gaps.see(state.seqno):
                log.debug("EGM: %d robot messages lost before seqno %d", self._gaps.last_gap, state.seqno)
            if self._gaps.restarts != restarts:
                self._prev_target = None  # a new EGM session: start from where the robot is
            if newest is not None:
                self._skipped += 1
            newest = state
            self._robot_addr = state.addr

    def _socket_error(self, what: str) -> None:
        self._socket_errors += 1
        self._last_error = what
        log.debug("EGM socket: %s", what)

    # --- answers ---------------------------------------------------------------------------------
    def answer(
        self, state: RobotState, joints_rad: ArrayLike, speed_rad_s: ArrayLike | None = None
    ) -> NDArray[np.float64] | None:
        """Send one EgmSensor joint target for ``state`` to the address it came from.

        Returns the target actually sent, after the limits (`clamp_target`), in radians, or None if
        the send failed (counted; the next answer steps from the last target that did go out).
        ``speed_rad_s`` (EGM's speedRef, a feed-forward the controller may use) is clipped to the SPEC §2
        speeds; a non-finite speed is sent as zero."""
        want = np.asarray(joints_rad, dtype=np.float64).reshape(N_JOINTS)
        if self._prev_target is None:
            prev = np.asarray(state.joints_rad, dtype=np.float64)
            dt_s = ROBOT_CYCLE_S
        else:
            prev = self._prev_target
            dt_s = self._step_s(state)
        target = clamp_target(prev, want, dt_s)
        speed = None
        if speed_rad_s is not None:
            v = np.asarray(speed_rad_s, dtype=np.float64).reshape(N_JOINTS)
            speed = np.clip(np.where(np.isfinite(v), v, 0.0), -JOINT_SPEED_RAD_S, JOINT_SPEED_RAD_S)
        seqno = (self._seqno + 1) % SEQNO_MOD
        tm_ms = (self._clock_ns() - self._t0_ns) // 1_000_000
        data = encode_sensor(seqno=seqno, tm_ms=tm_ms, joints_rad=target, speed_rad_s=speed)
        try:
            self._sock.sendto(data, state.addr)
        except OSError as exc:
            self._socket_error(f"send to {state.addr[0]}:{state.addr[1]}: {exc}")
            return None
        self._seqno = seqno
        self._answered += 1
        if not np.array_equal(target, want):
            self._clamped += 1
        self._prev_target = target
        self._prev_tm_ms, self._prev_t_ns = state.tm_ms, state.t_ns
        return target

    def _step_s(self, state: RobotState) -> float:
        """Time the controller allows between the previous answer's message and this one, capped."""
        step_ms = (state.tm_ms - self._prev_tm_ms) % SEQNO_MOD
        if 0 < step_ms < SEQNO_MOD // 2:
            dt_s = step_ms / 1000.0
        else:  # the controller's clock did not move (or went back): the station's receive times
            dt_s = max(state.t_ns - self._prev_t_ns, 0) / 1e9
        return min(dt_s, self.max_dt_s)

    def reset_target(self) -> None:
        """Forget the previous target: the next answer steps from the robot's feedback (after a stop)."""
        self._prev_target = None

    # --- counters --------------------------------------------------------------------------------
    @property
    def skipped(self) -> int:
        """Messages read but superseded before they were answered (the loop reads this every tick)."""
        return self._skipped

    def status(self) -> EgmLinkStatus:
        g = self._gaps
        return EgmLinkStatus(
            port=self.port,
            received=self._received,
            answered=self._answered,
            skipped=self._skipped,
            corrupt=self._corrupt,
            socket_errors=self._socket_errors,
            clamped=self._clamped,
            robot_lost=g.lost,
            robot_gaps=g.gaps,
            robot_last_gap=g.last_gap,
            robot_restarts=g.restarts,
            last_robot_seqno=g.last,
            robot_addr=self._robot_addr,
            last_error=self._last_error,
        )
