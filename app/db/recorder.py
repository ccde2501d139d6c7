"""The batched recorder: one writer thread that owns every write the control loop asks for.

Why: the control tick runs at 1 kHz and must never wait for a disk. It hands rows to
:meth:`Recorder.record_sample`, which only appends to an in-memory buffer (never blocks; when the buffer
is full the sample is dropped and counted). The writer thread inserts buffered samples in batches
(``executemany``), committing at most ``commit_interval_s`` after they arrive (default 50 ms, inside the
100 ms the issue allows). Events and other writes (:meth:`record_event`, :meth:`submit`) go through a
separate, unbounded queue and are committed at once: the writer wakes, writes the samples buffered so
far, then the event, and commits (PsychoPy lost data when it saved only at exit; we commit as we go).
:meth:`stop` always drains what is left, in ``finally``.
"""

from __future__ import annotations

import collections
import datetime as dt
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import (
    SAMPLE_BUTTON_COLUMNS,
    SAMPLE_COMMAND_COLUMNS,
    SAMPLE_COUNT_COLUMNS,
    SAMPLE_JOINT_COLUMNS,
    SAMPLE_NEWTON_COLUMNS,
    SAMPLE_POSE_COLUMNS,
    SAMPLE_SIGNAL_COLUMNS,
    SampleRow,
    utcnow,
)
from app.db.records import create_event
from app.db.session import make_sessionmaker

logger = logging.getLogger(__name__)
T = TypeVar("T")

SAMPLE_TABLE = SampleRow.__table__


@dataclass(frozen=True, slots=True)
class SampleRecord:
    """One control tick as the control loop has it (sequences may be tuples, lists or numpy arrays).

    The input that drove the arm: ``buttons``: (mask, speed level) of the button box, or ``counts``: the
    8 raw ADC counts and ``newtons``: the 8 tared forces, N (zero at rest) of the pedal. ``signal``: the
    mapped (Fx, Fy, Fz, M) in N and N·m (pedal); ``command``: the gated velocity sent to the arm
    (vx, vy, vz mm/s, wz rad/s); ``pose``: tool (x, y, z) mm and yaw rad; ``joints``: 6 rad.
    """

    t_ns: int
    seq: int
    buttons: Sequence[int] | None = None
    counts: Sequence[int] | None = None
    newtons: Sequence[float] | None = None
    signal: Sequence[float] | None = None
    command: Sequence[float] | None = None
    pose: Sequence[float] | None = None
    joints: Sequence[float] | None = None
    trial_id: int | None = None
    capture_id: int | None = None


@dataclass(frozen=True)
class RecorderConfig:
    """How the recorder trades memory for never blocking the control tick."""

    # Samples buffered before new ones are dropped: 120 s at 1 kHz, so a slow disk for a while loses nothing.
    max_buffered_samples: int = 120_000
    # Samples are committed at most this long after they arrive (the issue allows 100 ms).
    commit_interval_s: float = 0.05
    # Rows per INSERT batch: big enough to amortise the statement, small enough to keep commits short.
    batch_size: int = 5_000
    # How long stop() waits for the writer to drain before giving up (it logs what was left).
    stop_timeout_s: float = 30.0


@dataclass(frozen=True)
class RecorderStats:
    received: int
    written: int
    dropped: int
    rejected: int
    batches: int
    commands: int
    buffered: int
    errors: int


class _Command:
    __slots__ = ("fn", "future")

    def __init__(self, fn: Callable[[Session], Any]) -> None:
        self.fn = fn
        self.future: Future[Any] = Future()


# Every samples column but the id, in table order: the tuple layout of one batched row.
SAMPLE_COLUMNS: tuple[str, ...] = tuple(c.name for c in SAMPLE_TABLE.columns if c.name != "id")
_GROUPS = (
    (SAMPLE_BUTTON_COLUMNS, "buttons", int),
    (SAMPLE_COUNT_COLUMNS, "counts", int),
    (SAMPLE_NEWTON_COLUMNS, "newtons", float),
    (SAMPLE_SIGNAL_COLUMNS, "signal", float),
    (SAMPLE_COMMAND_COLUMNS, "command", float),
    (SAMPLE_POSE_COLUMNS, "pose", float),
    (SAMPLE_JOINT_COLUMNS, "joints", float),
)
assert SAMPLE_COLUMNS == ("trial_id", "capture_id", "t_ns", "seq", *(c for names, _, _ in _GROUPS for c in names))


def sample_to_tuple(sample: SampleRecord | Mapping[str, Any]) -> tuple[Any, ...]:
    """One sample as the values of SAMPLE_COLUMNS (a Mapping is read by column name; missing -> NULL)."""
    if isinstance(sample, Mapping):
        unknown = set(sample) - set(SAMPLE_COLUMNS)
        if unknown:
            raise ValueError(f"unknown sample columns {sorted(unknown)}")
        return tuple(sample.get(c) for c in SAMPLE_COLUMNS)
    values: list[Any] = [sample.trial_id, sample.capture_id, int(sample.t_ns), int(sample.seq)]
    for names, attribute, cast in _GROUPS:
        group = getattr(sample, attribute)
        if group is None:
            values.extend([None] * len(names))
            continue
        if len(group) != len(names):
            raise ValueError(f"expected {len(names)} {attribute} values, got {len(group)}")
        values.extend(None if v is None else cast(v) for v in group)  # a button capture has no level
    return tuple(values)


def sample_to_row(sample: SampleRecord | Mapping[str, Any]) -> dict[str, Any]:
    """A sample as a ``samples`` row dict (for callers that want names, e.g. the benchmark's plain loop)."""
    return dict(zip(SAMPLE_COLUMNS, sample_to_tuple(sample), strict=True))


def _insert_sql(paramstyle: str) -> str:
    # The driver's own executemany with plain tuples: about twice as fast as SQLAlchemy's dict binding.
    marker = "?" if paramstyle == "qmark" else "%s"
    return (f"INSERT INTO samples ({', '.join(SAMPLE_COLUMNS)}) "
            f"VALUES ({', '.join([marker] * len(SAMPLE_COLUMNS))})")


class Recorder:
    """Writes samples in batches and events at once, on its own thread. Use as a context manager."""

    def __init__(
        self, target: sessionmaker[Session] | Engine, *, config: RecorderConfig | None = None
    ) -> None:
        self.config = config or RecorderConfig()
        self._sessionmaker = make_sessionmaker(target) if isinstance(target, Engine) else target
        # A deque, not a queue.Queue: append/popleft are atomic under the GIL and take no lock, so the
        # control thread's cost per sample is one length check and one append.
        self._samples: collections.deque[SampleRecord | Mapping[str, Any]] = collections.deque()
        self._commands: collections.deque[_Command] = collections.deque()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._received = 0
        self._dropped = 0
        self._written = 0
        self._rejected = 0
        self._batches = 0
        self._commands_done = 0
        self._errors = 0

    # -- lifecycle ------------------------------------------------------------------------------------
    def start(self) -> Recorder:
        if self._thread is not None:
            return self
        self._stopping.clear()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float | None = None) -> None:
        """Write everything buffered, then end the writer thread."""
        thread = self._thread
        if thread is None:
            return
        self._stopping.set()
        self._wake.set()
        thread.join(self.config.stop_timeout_s if timeout is None else timeout)
        if thread.is_alive():
            logger.error("recorder did not drain in time; %d samples still buffered", len(self._samples))
        else:
            self._thread = None

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- producers (any thread) -----------------------------------------------------------------------
    def record_sample(self, sample: SampleRecord | Mapping[str, Any]) -> bool:
        """Buffer one sample; never blocks. False (and counted as dropped) when the buffer is full."""
        self._received += 1
        if len(self._samples) >= self.config.max_buffered_samples:
            self._dropped += 1
            return False
        self._samples.append(sample)
        return True

    def record_samples(self, samples: Iterable[SampleRecord | Mapping[str, Any]]) -> int:
        """Buffer many samples; returns how many were accepted (the rest are counted as dropped)."""
        accepted = 0
        for sample in samples:
            accepted += self.record_sample(sample)
        return accepted

    def submit(self, fn: Callable[[Session], T]) -> Future[T]:
        """Run ``fn(session)`` on the writer thread after the samples buffered so far; commit at once.

        The returned Future holds ``fn``'s result once committed (or its exception). Callers on the
        control thread ignore it; request handlers may wait on it.
        """
        command = _Command(fn)
        if self._thread is None:
            raise RuntimeError("recorder is not running: call start() first")
        self._commands.append(command)
        self._wake.set()
        return command.future

    def record_event(
        self,
        *,
        type: str,
        source: str = "station",
        t_ns: int | None = None,
        subject_id: int | None = None,
        trial_id: int | None = None,
        capture_id: int | None = None,
        payload: dict[str, Any] | None = None,
        idempotency_key: str | None = None,
        task_clock_s: float | None = None,
    ) -> Future[int]:
        """Record an event (Future -> event id). Without ``t_ns`` it happens now; with one, its UTC is
        that moment's too (the wall clock now, less the monotonic time since), not when it is written."""
        now_ns, now_at = time.monotonic_ns(), utcnow()
        t_ns = now_ns if t_ns is None else t_ns
        at = now_at - dt.timedelta(microseconds=(now_ns - t_ns) / 1000)

        def write(session: Session) -> int:
            event, _created = create_event(
                session, type=type, source=source, t_ns=t_ns, at=at, subject_id=subject_id,
                trial_id=trial_id, capture_id=capture_id, payload=payload, idempotency_key=idempotency_key,
                task_clock_s=task_clock_s,
            )
            return event.id

        return self.submit(write)

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything buffered before this call is committed; False on timeout."""
        if not self.running:
            return not self._samples and not self._commands
        try:
            self.submit(lambda session: None).result(timeout)
        except TimeoutError:
            return False
        return True

    def stats(self) -> RecorderStats:
        return RecorderStats(
            received=self._received, written=self._written, dropped=self._dropped, rejected=self._rejected,
            batches=self._batches, commands=self._commands_done, buffered=len(self._samples),
            errors=self._errors,
        )

    # -- the writer thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                self._wake.wait(self.config.commit_interval_s)
                self._wake.clear()
                self._write_pending()
        except Exception:  # noqa: BLE001 - a writer bug must be logged, then the drain below still runs
            self._errors += 1
            logger.exception("recorder writer failed; draining what is left")
        finally:
            # Drain: samples and commands that arrived until now, even after an error above.
            for _ in range(1000):
                if not self._samples and not self._commands:
                    break
                try:
                    self._write_pending()
                except Exception:  # noqa: BLE001
                    self._errors += 1
                    logger.exception("recorder drain failed")
                    break

    def _take_samples(self, limit: int) -> list[tuple[Any, ...]]:
        rows: list[tuple[Any, ...]] = []
        popleft = self._samples.popleft
        while len(rows) < limit:
            try:
                sample = popleft()
            except IndexError:
                break
            try:
                rows.append(sample_to_tuple(sample))
            except (TypeError, ValueError):
                self._rejected += 1
                logger.exception("sample rejected")
        return rows

    def _write_pending(self) -> None:
        while self._samples or self._commands:
            commands: list[_Command] = []
            while self._commands:
                commands.append(self._commands.popleft())
            # With commands waiting, write every sample buffered before them first (their order);
            # otherwise one batch at a time so each transaction stays short.
            limit = len(self._samples) if commands else self.config.batch_size
            rows = self._take_samples(limit)
            if rows or commands:
                self._write(rows, commands)

    def _write(self, rows: list[tuple[Any, ...]], commands: list[_Command]) -> None:
        try:
            with self._sessionmaker() as session:
                if rows:
                    self._insert(session, rows)
                results = [command.fn(session) for command in commands]
                session.commit()
        except Exception:  # noqa: BLE001 - isolate the failing part so the rest is still committed
            logger.exception("recorder batch failed; retrying its parts one by one")
            self._errors += 1
            self._write_rows_one_by_one(rows)
            for command in commands:
                self._run_command_alone(command)
            return
        self._written += len(rows)
        self._batches += 1 if rows else 0
        for command, result in zip(commands, results, strict=True):
            self._commands_done += 1
            command.future.set_result(result)

    def _write_rows_one_by_one(self, rows: list[tuple[Any, ...]]) -> None:
        if not rows:
            return
        try:
            with self._sessionmaker() as session:
                self._insert(session, rows)
                session.commit()
                self._written += len(rows)
                return
        except Exception:  # noqa: BLE001
            pass
        for row in rows:
            try:
                with self._sessionmaker() as session:
                    self._insert(session, [row])
                    session.commit()
                self._written += 1
            except Exception:  # noqa: BLE001
                self._rejected += 1
                logger.warning("sample rejected by the database: trial=%s seq=%s", row[0], row[3])

    @staticmethod
    def _insert(session: Session, rows: list[tuple[Any, ...]]) -> None:
        connection = session.connection()
        connection.exec_driver_sql(_insert_sql(connection.dialect.paramstyle), rows)

    def _run_command_alone(self, command: _Command) -> None:
        try:
            with self._sessionmaker() as session:
                result = command.fn(session)
                session.commit()
        except Exception as exc:  # noqa: BLE001 - the caller sees it through the Future
            self._commands_done += 1
            command.future.set_exception(exc)
            return
        self._commands_done += 1
        command.future.set_result(result)
