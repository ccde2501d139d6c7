"""How fast the recorder writes samples (compressed blocks) to SQLite, next to one INSERT and commit per row.

SPEC §8: recording must sustain at least 20 000 samples/s to SQLite and never block the control tick.
The plain alternative, measured in the same run on the same rows and the same database settings (WAL,
synchronous=NORMAL), is what a first version writes: ``INSERT`` one row per sample into a table with a
column per value (the layout before migration 0005), and commit.
Also reported: the longest time one ``record_sample()`` call held the caller (the control thread's cost),
and the samples dropped (should be 0 at these rates).
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import BigInteger, Column, Float, Integer, MetaData, Table, insert

from app.db.blocks import INT_COLUMNS
from app.db.migrate import upgrade_to_head
from app.db.recorder import SAMPLE_COLUMNS, Recorder, SampleRecord, sample_to_row
from app.db.session import make_engine, make_sessionmaker

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecorderBenchConfig:
    samples: int = 100_000  # 100 s of 1 kHz recording
    plain_samples: int = 3_000  # the per-row loop is slow; its rate is stable after a few thousand rows
    target_per_s: float = 20_000.0  # SPEC §8


def _rows(n: int) -> list[SampleRecord]:
    return [
        SampleRecord(
            t_ns=10**12 + i * 1_000_000, seq=i, counts=tuple(500 + (i + k) % 50 for k in range(8)),
            newtons=tuple(0.01 * ((i + k) % 300) - 1.5 for k in range(8)), signal=(0.5, -0.25, 1.0, 0.01),
            command=(12.5, 0.0, -3.0, 0.0),
            pose=(300.0, 0.0, 450.0, 0.1), joints=(0.0, 0.1, -0.2, 0.3, -0.4, 0.5),
        )
        for i in range(n)
    ]


def _recorder_rate(url: str, rows: list[SampleRecord]) -> tuple[float, float, int]:
    engine = make_engine(url)
    recorder = Recorder(make_sessionmaker(engine)).start()
    worst_call = 0.0
    t0 = time.perf_counter()
    for row in rows:
        c0 = time.perf_counter()
        recorder.record_sample(row)
        worst_call = max(worst_call, time.perf_counter() - c0)
    recorder.stop()
    elapsed = time.perf_counter() - t0
    dropped = recorder.stats().dropped
    engine.dispose()
    return len(rows) / elapsed, worst_call, dropped


def _row_table() -> Table:
    """A row per sample: the samples table as migration 0003 left it."""
    def kind(name: str) -> type:
        return BigInteger if name in ("t_ns", "seq") else Integer if name in (*INT_COLUMNS, "trial_id",
                                                                               "capture_id") else Float
    return Table("samples", MetaData(), Column("id", Integer, primary_key=True),
                 *(Column(name, kind(name)) for name in SAMPLE_COLUMNS))


def _plain_rate(url: str, rows: list[SampleRecord]) -> float:
    engine = make_engine(url)
    table = _row_table()
    table.create(engine)
    statement = insert(table)
    t0 = time.perf_counter()
    with engine.connect() as connection:
        for row in rows:
            connection.execute(statement, sample_to_row(row))
            connection.commit()
    elapsed = time.perf_counter() - t0
    engine.dispose()
    return len(rows) / elapsed


def main(config: RecorderBenchConfig | None = None) -> None:
    cfg = config or RecorderBenchConfig()
    with tempfile.TemporaryDirectory() as folder:
        batched_url = f"sqlite:///{Path(folder) / 'batched.db'}"
        plain_url = f"sqlite:///{Path(folder) / 'plain.db'}"
        upgrade_to_head(batched_url)
        upgrade_to_head(plain_url)
        rows = _rows(cfg.samples)
        rate, worst_call, dropped = _recorder_rate(batched_url, rows)
        plain = _plain_rate(plain_url, rows[: cfg.plain_samples])
    print(f"recorder (batched, WAL):      {rate:12,.0f} samples/s  ({cfg.samples:,} samples, dropped {dropped})")
    print(f"plain INSERT+commit per row:  {plain:12,.0f} samples/s  ({cfg.plain_samples:,} samples)")
    print(f"ratio batched / plain:        {rate / plain:12.1f} x")
    print(f"vs SPEC §8 target 20 000/s:   {rate / cfg.target_per_s:12.2f} x")
    print(f"longest record_sample() call: {worst_call * 1e6:12.1f} µs (the control thread's cost)")


if __name__ == "__main__":
    main()
