"""The batched recorder: one writer thread that owns every write the control loop asks for.

Why: the control tick runs at 1 kHz and must never wait for a disk. It hands rows to
:meth:`Recorder.record_sample`, which only appends to an in-memory buffer (never blocks; when the buffer
is full the sample is dropped and counted). The writer thread gathers buffered samples into blocks of
about ``block_s`` (100 ms, at most ``block_samples``) per trial or capture and commits each block as one
compressed ``sample_blocks`` row (app/db/blocks.py), so a crash loses at most the block being filled.
Events and other writes (:meth:`record_event`, :meth:`submit`) go through a separate, unbounded queue
and are committed at once: the writer wakes, closes the blocks open so far, writes them, then the event,
and commits (PsychoPy lost data when it saved only at exit; we commit as we go).
:meth:`stop` always drains what is left, in ``finally``.

Losing the database (a shared PostgreSQL server across the network, docs/MULTISITE.md): a write that
fails for want of a connection puts its sample blocks in the local spool (app/db/spool.py) and keeps its
commands in memory, in order; the recorder tells ``on_lost`` (the station stops the run), tries the
database again every ``retry_s``, and once it answers replays the spool, then the held commands, then
tells ``on_back``. A block the database refuses for its content is still rejected and counted.

A full disk is the same loss, on SQLite too: a write refused for want of space (SQLITE_FULL, PostgreSQL's
53100) stops the run the same way; blocks go to the spool when it has room, else stay in memory up to
``max_kept_samples`` and beyond that are counted lost, per trial (a ``samples_lost`` event of the trial,
written once the database takes writes again). Nothing is dropped without being counted.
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
from typing import TYPE_CHECKING, Any, TypeVar

from sqlalchemy import Engine, insert, text
from sqlalchemy.exc import InterfaceError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from app.db.blocks import SAMPLE_FIELDS, FloatWidth, SampleKind, block_row, columns_from_rows
from app.db.models import (
    SAMPLE_BUTTON_COLUMNS,
    SAMPLE_COMMAND_COLUMNS,
    SAMPLE_COUNT_COLUMNS,
    SAMPLE_JOINT_COLUMNS,
    SAMPLE_NEWTON_COLUMNS,
    SAMPLE_POSE_COLUMNS,
    SAMPLE_SIGNAL_COLUMNS,
    SampleBlock,
    table_of,
    utcnow,
)
from app.db.records import create_event, jsonable
from app.db.session import is_disk_full, make_sessionmaker
from app.db.spool import Spool

if TYPE_CHECKING:
    import numpy as np

logger = logging.getLogger(__name__)
T = TypeVar("T")

BLOCK_TABLE = table_of(SampleBlock)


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
    buttons: Sequence[int | None] | np.ndarray | None = None  # level None: not known (a capture)
    counts: Sequence[int] | np.ndarray | None = None
    newtons: Sequence[float] | np.ndarray | None = None
    signal: Sequence[float] | np.ndarray | None = None
    command: Sequence[float] | np.ndarray | None = None
    pose: Sequence[float] | np.ndarray | None = None
    joints: Sequence[float] | np.ndarray | None = None
    trial_id: int | None = None
    capture_id: int | None = None
    # tick: a control tick; frame: a device frame as the link received it (None: frame for a capture,
    # else tick; app/db/models.py SampleBlock.kind)
    kind: SampleKind | None = None


@dataclass(frozen=True)
class RecorderConfig:
    """How the recorder trades memory for never blocking the control tick."""

    # Samples buffered before new ones are dropped: 120 s at 1 kHz, so a slow disk for a while loses nothing.
    max_buffered_samples: int = 120_000
    # How often the writer wakes to close blocks and commit events without a wake-up call.
    commit_interval_s: float = 0.05
    # A block is closed and committed once its first sample is this old (a crash loses at most one block).
    block_s: float = 0.1
    # ... or once it holds this many samples (100 ms at the 1 kHz tick).
    block_samples: int = 100
    # Samples per transaction when a backlog is written: short commits, a few dozen blocks each.
    batch_size: int = 5_000
    # Float columns stored as float32 (7 significant digits; 4) or float64 (8): app/db/blocks.py.
    float_width: FloatWidth = 4
    # How long stop() waits for the writer to drain before giving up (it logs what was left).
    stop_timeout_s: float = 30.0
    # Samples kept in memory while neither the database nor the spool can take them (a full disk under
    # both): 10 min at 1 kHz, a few tens of MB as compressed blocks. Beyond, they are counted lost.
    max_kept_samples: int = 600_000


@dataclass(frozen=True)
class RecorderStats:
    received: int
    written: int
    dropped: int
    rejected: int
    batches: int  # sample blocks written
    commands: int
    buffered: int
    errors: int
    database_lost: bool = False  # the last write found no database; samples go to the spool
    spooled: int = 0  # sample blocks waiting in the spool
    held: int = 0  # commands (events, run results) waiting for the database
    loss: str | None = None  # why the database takes no writes: "unreachable" or "disk full"
    kept: int = 0  # samples waiting in memory (the spool could not take them either)
    samples_lost: int = 0  # samples neither written, spooled nor kept: counted in their trial's record


class _Command:
    __slots__ = ("fn", "future")

    def __init__(self, fn: Callable[[Session], Any]) -> None:
        self.fn = fn
        self.future: Future[Any] = Future()


# The tuple layout of one buffered sample: its trial, capture and kind, then every field of a block.
SAMPLE_COLUMNS: tuple[str, ...] = ("trial_id", "capture_id", "kind", *SAMPLE_FIELDS)
_GROUPS = (
    (SAMPLE_BUTTON_COLUMNS, "buttons"),
    (SAMPLE_COUNT_COLUMNS, "counts"),
    (SAMPLE_NEWTON_COLUMNS, "newtons"),
    (SAMPLE_SIGNAL_COLUMNS, "signal"),
    (SAMPLE_COMMAND_COLUMNS, "command"),
    (SAMPLE_POSE_COLUMNS, "pose"),
    (SAMPLE_JOINT_COLUMNS, "joints"),
)
assert SAMPLE_COLUMNS == ("trial_id", "capture_id", "kind", "t_ns", "seq",
                          *(c for names, _ in _GROUPS for c in names))


def sample_to_tuple(sample: SampleRecord | Mapping[str, Any]) -> tuple[Any, ...]:
    """One sample as the values of SAMPLE_COLUMNS (a Mapping is read by column name; missing -> NULL)."""
    if isinstance(sample, Mapping):
        unknown = set(sample) - set(SAMPLE_COLUMNS)
        if unknown:
            raise ValueError(f"unknown sample columns {sorted(unknown)}")
        return tuple(sample.get(c) for c in SAMPLE_COLUMNS)
    values: list[Any] = [sample.trial_id, sample.capture_id, sample.kind, int(sample.t_ns), int(sample.seq)]
    for names, attribute in _GROUPS:
        group = getattr(sample, attribute)
        if group is None:
            values.extend([None] * len(names))
            continue
        if len(group) != len(names):
            raise ValueError(f"expected {len(names)} {attribute} values, got {len(group)}")
        # No cast per value: the block's one numpy conversion types them (None, e.g. a button capture's
        # missing level, becomes empty) and a value that is no number rejects only its own sample.
        values.extend(group)
    return tuple(values)


def sample_to_row(sample: SampleRecord | Mapping[str, Any]) -> dict[str, Any]:
    """A sample as a dict by column name (for callers that want names, e.g. the benchmark's row layout)."""
    return dict(zip(SAMPLE_COLUMNS, sample_to_tuple(sample), strict=True))


def blocks_from_tuples(
    rows: Sequence[tuple[Any, ...]], *, block_samples: int, float_width: FloatWidth = 4,
) -> list[dict[str, Any]]:
    """``sample_blocks`` rows for buffered samples (SAMPLE_COLUMNS tuples): grouped by trial, capture and kind
    in arrival order, at most ``block_samples`` each."""
    groups: dict[tuple[Any, Any, Any], list[tuple[Any, ...]]] = {}
    for row in rows:
        kind = row[2] or ("frame" if row[1] is not None else "tick")
        groups.setdefault((row[0], row[1], kind), []).append(row[3:])
    blocks = []
    for (trial_id, capture_id, kind), values in groups.items():
        for start in range(0, len(values), block_samples):
            columns = columns_from_rows(values[start:start + block_samples])
            blocks.append(block_row(columns, trial_id=trial_id, capture_id=capture_id, float_width=float_width,
                                    kind=kind))
    return blocks


class Recorder:
    """Writes samples in batches and events at once, on its own thread. Use as a context manager."""

    def __init__(
        self, target: sessionmaker[Session] | Engine, *, config: RecorderConfig | None = None,
        spool: Spool | None = None, on_lost: Callable[[], None] | None = None,
        on_back: Callable[[], None] | None = None, retry_s: float = 1.0,
    ) -> None:
        self.config = config or RecorderConfig()
        self._sessionmaker = make_sessionmaker(target) if isinstance(target, Engine) else target
        self._spool = spool
        self._on_lost, self._on_back, self._retry_s = on_lost, on_back, retry_s
        # blocks spooled by an earlier run of the station are replayed once the database answers
        self._lost = spool is not None and len(spool) > 0
        self._loss: str | None = "unreachable" if self._lost else None
        self._last_try = 0.0
        # blocks neither the database nor the spool could take (the writer thread's), and what went
        # beyond their bound, per trial (None: a capture's or an idle tick's), until it is recorded
        self._kept: collections.deque[dict[str, Any]] = collections.deque()
        self._kept_samples = 0
        self._samples_lost: collections.Counter[tuple[int | None, int | None]] = collections.Counter()
        self._samples_lost_total = 0
        self._held: collections.deque[_Command] = collections.deque()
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
        # The block being filled (writer thread only): samples taken from the buffer, not yet written.
        self._open: list[tuple[Any, ...]] = []
        self._open_since = 0.0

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
            return not self._samples and not self._commands and not self._open
        try:
            self.submit(lambda session: None).result(timeout)
        except TimeoutError:
            return False
        return True

    def stats(self) -> RecorderStats:
        return RecorderStats(
            received=self._received, written=self._written, dropped=self._dropped, rejected=self._rejected,
            batches=self._batches, commands=self._commands_done, buffered=len(self._samples) + len(self._open),
            errors=self._errors, database_lost=self._lost,
            spooled=0 if self._spool is None else len(self._spool), held=len(self._held),
            loss=self._loss if self._lost else None, kept=self._kept_samples,
            samples_lost=self._samples_lost_total,
        )

    # -- the writer thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                self._wake.wait(self.config.commit_interval_s)
                self._wake.clear()
                self._write_pending()
                if self._lost and time.monotonic() - self._last_try >= self._retry_s:
                    self._reconnect()
        except Exception:  # noqa: BLE001 - a writer bug must be logged, then the drain below still runs
            self._errors += 1
            logger.exception("recorder writer failed; draining what is left")
        finally:
            # Drain: samples and commands that arrived until now, even after an error above.
            for _ in range(1000):
                if not self._samples and not self._commands and not self._open:
                    break
                try:
                    self._write_pending(close=True)
                except Exception:  # noqa: BLE001
                    self._errors += 1
                    logger.exception("recorder drain failed")
                    break
            if self._kept or self._held:  # the database still took no writes: memory ends with the process
                logger.error("stopping while the database takes no writes (%s): %d samples kept in memory and %d "
                             "writes are lost (the spool keeps %d blocks)", self._loss, self._kept_samples,
                             len(self._held), 0 if self._spool is None else len(self._spool))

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

    def _write_pending(self, *, close: bool = False) -> None:
        """Move buffered samples into the open block; write it once due (or when ``close``), with commands."""
        config = self.config
        while True:
            commands: list[_Command] = []
            while self._commands:
                commands.append(self._commands.popleft())
            # With commands waiting, every sample buffered before them is written first (their order).
            taken = self._take_samples(len(self._samples) if commands else config.batch_size)
            if taken and not self._open:
                self._open_since = time.monotonic()
            self._open.extend(taken)
            due = bool(self._open) and (
                close or bool(commands) or len(self._open) >= config.block_samples
                or time.monotonic() - self._open_since >= config.block_s
            )
            if not due and not commands:
                return
            rows: list[tuple[Any, ...]] = []
            if due:
                rows, self._open = self._open, []
            self._write(rows, commands)
            if not self._samples and not self._commands:
                return

    # -- losing the database --------------------------------------------------------------------------
    def _connection_lost(self, exc: BaseException) -> bool:
        """True when ``exc`` says the database cannot take writes now (not that it refused what was
        written): its disk is full (any backend), or it is unreachable (with a spool, and not on SQLite,
        whose other OperationalErrors are a local file's: locked, busy)."""
        if not isinstance(exc, OperationalError | InterfaceError):
            return False
        if is_disk_full(exc):
            self._loss = "disk full"
            return True
        bind = self._sessionmaker.kw.get("bind")
        if self._spool is None or getattr(getattr(bind, "dialect", None), "name", "") == "sqlite":
            return False
        self._loss = "unreachable"
        return True

    def _hold(self, blocks: list[dict[str, Any]], commands: Sequence[_Command]) -> None:
        """Keep what could not be written: blocks in the spool (on disk) or in memory, commands in order
        (memory); the samples kept count as written, those beyond the memory's bound as lost."""
        self._keep(blocks)
        self._held.extend(commands)
        if not self._lost:
            self._lost = True
            self._loss = self._loss or "unreachable"
            self._last_try = time.monotonic()
            where = self._spool.folder if self._spool is not None else "memory"
            logger.error("the database takes no writes (%s): samples go to %s until it does", self._loss, where)
            if self._on_lost is not None:
                # its own thread: the callback stops the run, whose result comes back here as a command
                threading.Thread(target=self._on_lost, name="recorder-lost", daemon=True).start()

    def _keep(self, blocks: Sequence[dict[str, Any]]) -> None:
        for block in blocks:
            n = int(block["n"])
            if self._spool is not None and not self._kept:  # (once in memory, the rest follow them there)
                try:
                    self._spool.put([block])
                except OSError as exc:  # the spool's disk is full too
                    logger.error("the spool %s cannot take samples (%s): they are kept in memory, up to %d",
                                 self._spool.folder, exc.strerror or exc, self.config.max_kept_samples)
                else:
                    self._written += n
                    continue
            if self._kept_samples + n > self.config.max_kept_samples:
                if not self._samples_lost_total:
                    logger.error("more than %d samples wait in memory: the station counts the rest as lost",
                                 self.config.max_kept_samples)
                self._samples_lost[block["trial_id"], block["capture_id"]] += n
                self._samples_lost_total += n
                continue
            self._kept.append(block)
            self._kept_samples += n
            self._written += n

    def _reconnect(self) -> None:
        """Try the database; when it answers, replay the spool and the blocks in memory, then the held
        commands in order, then record the samples lost per trial."""
        self._last_try = time.monotonic()
        try:
            with self._sessionmaker() as session:
                session.execute(text("SELECT 1"))
            if self._spool is not None:
                self._spool.replay(self._sessionmaker)
            self._replay_kept()
        except Exception as exc:  # noqa: BLE001 - still down (or full, or down again): the next try is in retry_s
            logger.info("the database still takes no writes: %s", type(exc).__name__)
            return
        while self._held:
            command = self._held.popleft()
            if not self._run_command_alone(command):
                return  # lost again: it was put back first in line
        while self._samples_lost:
            (trial_id, capture_id), n = next(iter(self._samples_lost.items()))
            if not self._run_command_alone(_Command(_lost_event(trial_id, capture_id, n, self._loss))):
                self._held.popleft()  # (put back by the failed try: the count stays in _samples_lost)
                return
            del self._samples_lost[trial_id, capture_id]
        self._lost = False
        logger.warning("the database takes writes again: the spool and the samples kept are written")
        if self._on_back is not None:
            threading.Thread(target=self._on_back, name="recorder-back", daemon=True).start()

    def _replay_kept(self) -> None:
        """Write the blocks kept in memory, oldest first, a few dozen a transaction."""
        while self._kept:
            batch = [self._kept[i] for i in range(min(50, len(self._kept)))]
            with self._sessionmaker() as session:
                session.execute(insert(BLOCK_TABLE), batch)
                session.commit()
            for block in batch:
                self._kept.popleft()
                self._kept_samples -= int(block["n"])
            self._batches += len(batch)

    def _write(self, rows: list[tuple[Any, ...]], commands: list[_Command]) -> None:
        blocks: list[dict[str, Any]] = []
        if self._lost:  # keep the order: nothing goes to the database before the spool is replayed
            self._hold(self._encode(rows), commands)
            return
        try:
            blocks = self._encode(rows)
            with self._sessionmaker() as session:
                if blocks:
                    session.execute(insert(BLOCK_TABLE), blocks)
                results = [command.fn(session) for command in commands]
                session.commit()
        except Exception as exc:  # noqa: BLE001 - isolate the failing part so the rest is still committed
            if self._connection_lost(exc):
                self._hold(blocks, commands)
                return
            logger.exception("recorder batch failed; retrying its parts one by one")
            self._errors += 1
            self._write_blocks_one_by_one(blocks)
            for i, command in enumerate(commands):
                if self._lost:  # the database went away meanwhile: the rest wait, in order
                    self._held.extend(commands[i:])
                    return
                self._run_command_alone(command)
            return
        self._written += len(rows)
        self._batches += len(blocks)
        for command, result in zip(commands, results, strict=True):
            self._commands_done += 1
            command.future.set_result(result)

    def _encode(self, rows: list[tuple[Any, ...]]) -> list[dict[str, Any]]:
        try:
            return blocks_from_tuples(rows, block_samples=self.config.block_samples,
                                      float_width=self.config.float_width)
        except (TypeError, ValueError):  # one bad value: encode sample by sample, rejecting only it
            logger.exception("a block could not be encoded; encoding its samples one by one")
        blocks = []
        for row in rows:
            try:
                blocks.extend(blocks_from_tuples([row], block_samples=1, float_width=self.config.float_width))
            except (TypeError, ValueError):
                self._rejected += 1
        return blocks

    def _write_blocks_one_by_one(self, blocks: list[dict[str, Any]]) -> None:
        for i, block in enumerate(blocks):
            if self._lost:
                self._hold(blocks[i:], ())
                return
            try:
                with self._sessionmaker() as session:
                    session.execute(insert(BLOCK_TABLE), [block])
                    session.commit()
                self._written += block["n"]
                self._batches += 1
            except Exception as exc:  # noqa: BLE001 - e.g. a trial id the database does not know
                if self._connection_lost(exc):
                    self._hold(blocks[i:], ())
                    return
                self._rejected += block["n"]
                logger.warning("%d samples rejected by the database: trial=%s capture=%s", block["n"],
                               block["trial_id"], block["capture_id"])

    def _run_command_alone(self, command: _Command) -> bool:
        """Run one command in its own transaction; False when the database was lost (it is held)."""
        try:
            with self._sessionmaker() as session:
                result = command.fn(session)
                session.commit()
        except Exception as exc:  # noqa: BLE001 - the caller sees it through the Future
            if self._connection_lost(exc):
                self._held.appendleft(command)
                if not self._lost:
                    self._hold([], ())
                return False
            self._commands_done += 1
            command.future.set_exception(exc)
            return True
        self._commands_done += 1
        command.future.set_result(result)
        return True


def _lost_event(trial_id: int | None, capture_id: int | None, n: int, loss: str | None) -> Callable[[Session], int]:
    """The trial's (or capture's) record of ``n`` samples the station could not keep (nor write, nor spool)."""

    def write(session: Session) -> int:
        event, _created = create_event(
            session, type="samples_lost", source="station", t_ns=time.monotonic_ns(), at=utcnow(),
            trial_id=trial_id, capture_id=capture_id,
            payload={"samples": n, "reason": loss or "the database took no writes"})
        return event.id

    return write


def sample_from_loop(row: Mapping[str, Any]) -> SampleRecord:
    """One tick of the control loop's ``on_sample`` as the recorder keeps it (the station's and the
    simulated study's one conversion)."""
    return SampleRecord(
        t_ns=row["t_ns"], seq=row["seq"] if row["seq"] is not None else -1, buttons=row.get("buttons"),
        counts=row["counts"], newtons=row["tared"], signal=row["signal"], command=row["cmd"],
        pose=(*row["tcp_mm"], row["yaw_rad"]), joints=row["q_rad"], trial_id=row["trial_id"])


def record_loop_event(recorder: Recorder, kind: str, event: Mapping[str, Any]) -> None:
    """One control-loop event (``on_event``) as a station event; runs are their trials' own fields."""
    if kind in ("run_started", "run_finished"):
        return
    payload = {k: v for k, v in event.items() if k not in ("kind", "t_ns", "trial_id", "task_clock_s")}
    recorder.record_event(type=kind, source="station", t_ns=event["t_ns"], trial_id=event.get("trial_id"),
                          payload=jsonable(payload), task_clock_s=event.get("task_clock_s"))
