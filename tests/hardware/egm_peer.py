"""An IRC5-like EGM robot side for the tests: the test's own second party, not the station's code path.

It does what the controller does once RAPID has run EGMActJoint/EGMRunJoint: every 4 ms by its own
clock it sends an ``EgmRobot`` message (header seqno and tm, feedBack joints in degrees, the motor, RAPID
and EGM states) to the station's port, and moves its arm toward the latest ``EgmSensor`` target within
the SPEC §2 joint ranges and speeds, as EGM's own limits would. It records every answer with the robot
message it followed, and every position its arm took, so a test can check what the station told it.

Messages are built with abb-robot-client's ``egm_pb2`` directly (not with hardware.arm.egm's encoder),
so the station's decoder is checked against a second writer of the same protocol.

``pace="clock"`` sends on the clock whatever happens, as an IRC5 does. ``pace="answered"`` also keeps
the 4 ms clock but does not send message k + 1 before the answer to message k has come (or
``answer_timeout_s`` has passed): on a loaded machine a test can then count "every message answered"
exactly instead of depending on the scheduler.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from abb_robot_client._egm_protobuf import egm_pb2

from hardware.arm.limits import JOINT_LOWER_RAD, JOINT_SPEED_RAD_S, JOINT_UPPER_RAD, N_JOINTS

CYCLE_S = 0.004


def encode_robot(
    *,
    seqno: int,
    tm_ms: int,
    joints_deg: Sequence[float],
    planned_deg: Sequence[float] | None = None,
    pose: tuple[Sequence[float], Sequence[float]] | None = None,
    time_us: int | None = None,
    motors_on: bool = True,
    rapid_running: bool = True,
    egm_running: bool = True,
) -> bytes:
    """One EgmRobot message as an IRC5 fills it (``pose`` is ((x, y, z) mm, (u0, u1, u2, u3)))."""
    m = egm_pb2.EgmRobot()
    m.header.seqno = seqno
    m.header.tm = tm_ms
    m.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    m.feedBack.joints.joints.extend(joints_deg)
    if pose is not None:
        (x, y, z), (u0, u1, u2, u3) = pose
        m.feedBack.cartesian.pos.x, m.feedBack.cartesian.pos.y, m.feedBack.cartesian.pos.z = x, y, z
        o = m.feedBack.cartesian.orient
        o.u0, o.u1, o.u2, o.u3 = u0, u1, u2, u3
    if time_us is not None:
        m.feedBack.time.sec, m.feedBack.time.usec = divmod(time_us, 1_000_000)
    if planned_deg is not None:
        m.planned.joints.joints.extend(planned_deg)
    m.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON if motors_on else egm_pb2.EgmMotorState.MOTORS_OFF
    m.rapidExecState.state = (egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING if rapid_running
                              else egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED)
    m.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING if egm_running else egm_pb2.EgmMCIState.MCI_STOPPED
    m.mciConvergenceMet = True
    data: bytes = m.SerializeToString()
    return data


@dataclass(frozen=True)
class SensorAnswer:
    """One EgmSensor message as the robot side read it; ``robot_*`` is the message it followed."""

    seqno: int
    tm_ms: int
    mtype: int
    joints_rad: tuple[float, ...]
    speed_rad_s: tuple[float, ...] | None
    robot_seqno: int = -1
    robot_tm_ms: int = -1


def decode_sensor(data: bytes) -> SensorAnswer:
    m = egm_pb2.EgmSensor()
    m.ParseFromString(data)
    speed = tuple(math.radians(v) for v in m.speedRef.joints.joints) if m.HasField("speedRef") else None
    return SensorAnswer(
        seqno=m.header.seqno,
        tm_ms=m.header.tm,
        mtype=m.header.mtype,
        joints_rad=tuple(math.radians(v) for v in m.planned.joints.joints),
        speed_rad_s=speed,
    )


class EgmPeer:
    """The robot side, on a thread of its own: `start`, `join`, then read what it recorded.

    ``cycles`` is how many 4 ms cycles it runs, one seqno each (from ``first_seqno``); a seqno in
    ``drop_seqnos`` is used up but not sent, as a datagram lost on the way would be. ``inject`` maps a
    seqno to raw datagrams sent from the same socket just before that message (corrupt ones, say)."""

    def __init__(
        self,
        station_port: int,
        *,
        cycles: int = 250,
        q0_rad: Sequence[float] = (0.0,) * N_JOINTS,
        pace: Literal["clock", "answered"] = "clock",
        drop_seqnos: Iterable[int] = (),
        inject: Mapping[int, Sequence[bytes]] | None = None,
        first_seqno: int = 1,
        answer_timeout_s: float = 5.0,
        host: str = "127.0.0.1",
    ) -> None:
        self.station = (host, station_port)
        self.cycles = cycles
        self.pace = pace
        self.drop_seqnos = frozenset(drop_seqnos)
        self.inject = {k: list(v) for k, v in (inject or {}).items()}
        self.first_seqno = first_seqno
        self.answer_timeout_s = answer_timeout_s
        self.q = np.array(q0_rad, dtype=np.float64)
        self.target: np.ndarray | None = None  # the latest answer's joints
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.address = self.sock.getsockname()
        self.sent_seqnos: list[int] = []  # robot messages sent, in order
        self.positions: list[np.ndarray] = []  # the arm at each message sent
        self.answers: list[SensorAnswer] = []
        self.undecodable = 0  # answers that did not parse
        self.answer_timeouts = 0  # pace="answered": waits that ran out
        self.error: BaseException | None = None
        self._last_sent: tuple[int, int] | None = None  # (seqno, tm) of the latest message sent
        self._answered_last = True
        self._extra: deque[bytes] = deque()
        self._thread = threading.Thread(target=self._run, name="egm-peer", daemon=True)

    def start(self) -> EgmPeer:
        self._thread.start()
        return self

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise AssertionError(f"the EGM peer did not finish within {timeout} s")
        if self.error is not None:
            raise self.error

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self.sock.close()

    # --- the controller's cycle ------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._cycle_all()
        except BaseException as exc:  # handed to the test by join()
            self.error = exc

    def _cycle_all(self) -> None:
        t0 = time.monotonic()
        due = t0
        prev_tm = None
        for k in range(self.cycles):
            self._read_until(due)
            if self.pace == "answered" and not self._answered_last:
                if not self._read_until(time.monotonic() + self.answer_timeout_s, stop_on_answer=True):
                    self.answer_timeouts += 1
            now = time.monotonic()
            if now > due + CYCLE_S:  # fell behind (a loaded machine): the clock goes on from now, no burst
                due = now
            tm_ms = round((due - t0) * 1000.0)
            if prev_tm is not None:
                self._move((tm_ms - prev_tm) / 1000.0)
            prev_tm = tm_ms
            seqno = self.first_seqno + k
            for raw in self.inject.get(seqno, ()):
                self.sock.sendto(raw, self.station)
            if seqno not in self.drop_seqnos:
                planned = None if self.target is None else np.degrees(self.target).tolist()
                self.sock.sendto(encode_robot(seqno=seqno, tm_ms=tm_ms, joints_deg=np.degrees(self.q).tolist(),
                                              planned_deg=planned, time_us=round((due - t0) * 1e6)),
                                 self.station)
                self._last_sent = (seqno, tm_ms)
                self._answered_last = False
                self.sent_seqnos.append(seqno)
                self.positions.append(self.q.copy())
            due += CYCLE_S
        # the answer to the last message
        if not self._answered_last:
            self._read_until(time.monotonic() + (self.answer_timeout_s if self.pace == "answered" else 0.2),
                             stop_on_answer=True)

    def _move(self, dt_s: float) -> None:
        """EGM's own motion toward the latest target: at most the joint speeds, never out of range."""
        if self.target is None:
            return
        reach = JOINT_SPEED_RAD_S * dt_s
        self.q = np.clip(self.q + np.clip(self.target - self.q, -reach, reach), JOINT_LOWER_RAD, JOINT_UPPER_RAD)

    def _read_until(self, until: float, *, stop_on_answer: bool = False) -> bool:
        """Read answers until the monotonic time ``until``; with stop_on_answer, until the next one."""
        while True:
            remaining = until - time.monotonic()
            if remaining <= 0:
                return False
            self.sock.settimeout(remaining)
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                return False
            except ConnectionRefusedError:  # the station's port closed: nothing more to read
                return False
            try:
                answer = decode_sensor(data)
            except Exception:
                self.undecodable += 1
                continue
            seq, tm = self._last_sent if self._last_sent else (-1, -1)
            self.answers.append(SensorAnswer(answer.seqno, answer.tm_ms, answer.mtype, answer.joints_rad,
                                             answer.speed_rad_s, robot_seqno=seq, robot_tm_ms=tm))
            if len(answer.joints_rad) == N_JOINTS:
                self.target = np.array(answer.joints_rad)
            self._answered_last = True
            if stop_on_answer:
                return True


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tests.hardware.egm_peer --port P --cycles N --q0 J1,...,J6`` (radians): the robot side
    in a process of its own (it shares no GIL with the station under test). Its one stdout line, at the
    end, is JSON: the seqnos sent, each answer's robot seqno and joints, and the arm at each message."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--cycles", type=int, default=250)
    ap.add_argument("--q0", default=",".join(["0"] * N_JOINTS))
    ap.add_argument("--pace", choices=("clock", "answered"), default="answered")
    ap.add_argument("--answer-timeout", type=float, default=5.0)
    args = ap.parse_args(argv)
    peer = EgmPeer(args.port, cycles=args.cycles, q0_rad=[float(v) for v in args.q0.split(",")],
                   pace=args.pace, answer_timeout_s=args.answer_timeout)
    peer.start()
    peer.join(args.cycles * CYCLE_S * 50 + 60)
    print(json.dumps({
        "sent": peer.sent_seqnos, "answer_timeouts": peer.answer_timeouts, "undecodable": peer.undecodable,
        "answers": [[a.robot_seqno, list(a.joints_rad)] for a in peer.answers],
        "positions": [p.tolist() for p in peer.positions],
    }), flush=True)
    peer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
