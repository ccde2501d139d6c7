"""The local spool: sample blocks a station could not write while its database was unreachable.

Why: on a multi-site study the database is a server across the network (docs/MULTISITE.md), and a
subject's samples must survive the link to it going down mid-trial. The recorder puts each block it
could not write here, one file per block, written to a temporary name, fsynced and renamed (a crash
leaves a whole block or none); on reconnect it replays the files in the order they were written and
removes each once its row is committed. A block already in the database (its row committed, the file
not yet removed when the station died) is recognised by its trial, capture, first and last t_ns and
count, and not written twice.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import SampleBlock, table_of

logger = logging.getLogger(__name__)

SUFFIX = ".block"
# kind: a pedal trial keeps its frames beside its ticks (0008); a spooled block must come back as the same
_HEADER_KEYS = ("trial_id", "capture_id", "kind", "t0_ns", "t1_ns", "n")


class Spool:
    """A folder of spooled sample blocks (``sample_blocks`` rows), oldest first."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._lock = threading.Lock()
        self._counter = 0

    def files(self) -> list[Path]:
        """The spooled blocks in the order they were written (names sort by that order)."""
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.iterdir() if p.suffix == SUFFIX)

    def __len__(self) -> int:
        return len(self.files())

    def put(self, blocks: Sequence[dict[str, Any]]) -> None:
        """Keep ``blocks`` (rows of sample_blocks) on disk, durably, before returning."""
        if not blocks:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        with self._lock:
            for block in blocks:
                self._counter += 1
                # nanoseconds then a counter: names sort in writing order, also across restarts
                name = f"{time.time_ns():020d}-{self._counter:08d}{SUFFIX}"
                header = json.dumps({k: block.get(k) for k in _HEADER_KEYS}).encode()
                tmp = self.folder / f".{name}.tmp"
                try:
                    with tmp.open("wb") as f:
                        f.write(header + b"\n" + bytes(block["data"]))
                        f.flush()
                        os.fsync(f.fileno())
                except OSError:  # a full disk: no half block left behind
                    tmp.unlink(missing_ok=True)
                    raise
                os.replace(tmp, self.folder / name)
            _fsync_dir(self.folder)

    @staticmethod
    def read(path: Path) -> dict[str, Any]:
        raw = path.read_bytes()
        header, _, data = raw.partition(b"\n")
        block = {**json.loads(header), "data": data}
        if block.get("kind") is None:  # a block spooled before kinds, or left unsaid: the group's own kind
            block["kind"] = "frame" if block.get("capture_id") is not None else "tick"
        return block

    def replay(self, factory: sessionmaker[Session]) -> int:
        """Write every spooled block to the database, oldest first; returns how many were written.

        A connection error propagates (the rest stay spooled for the next try)."""
        written = 0
        for path in self.files():
            block = self.read(path)
            with factory() as session:
                seen = session.scalar(select(SampleBlock.id).where(
                    SampleBlock.trial_id.is_(None) if block["trial_id"] is None
                    else SampleBlock.trial_id == block["trial_id"],
                    SampleBlock.capture_id.is_(None) if block["capture_id"] is None
                    else SampleBlock.capture_id == block["capture_id"],
                    SampleBlock.t0_ns == block["t0_ns"], SampleBlock.t1_ns == block["t1_ns"],
                    SampleBlock.kind == block["kind"], SampleBlock.n == block["n"]).limit(1))
                if seen is None:
                    session.execute(insert(table_of(SampleBlock)), [block])
                    session.commit()
                    written += 1
            path.unlink()
        if written:
            _fsync_dir(self.folder)
            logger.warning("replayed %d spooled sample blocks into the database", written)
        return written


def _fsync_dir(folder: Path) -> None:
    """Make a rename or unlink in ``folder`` durable (POSIX: fsync the directory)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
