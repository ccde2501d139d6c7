"""What a sample costs on disk: blocks (the station's layout) next to a row per sample, on the same samples.

The samples are real: the whole station (`create_app`: virtual pedal and button box behind ptys, the
control loop with pybullet, the recorder) runs a pedal wire trial with the virtual foot pushing in
changing directions, then a button peg trial with the buttons changing, ``trial_s`` each. The samples
the control loop handed to the recorder (its float64 values, caught at the hand-over) are then written, in the same run, into fresh SQLite files three ways: a row per sample (the layout
before migration 0005, its two indexes), blocks of float32 (what the recorder writes) and blocks of
float64 (what the migration writes from old databases). Bytes per sample = the file's growth over the
empty schema, WAL checkpointed, divided by the samples. Issue 14's goal: at most 48 bytes a sample.
"""

from __future__ import annotations

import logging
import math
import sqlite3
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.control.buttons import DOWN, FORWARD, LEFT, RIGHT, UP
from app.db.blocks import SAMPLE_FIELDS
from app.db.migrate import upgrade_to_head
from app.db.recorder import Recorder, RecorderConfig, sample_to_tuple
from app.db.session import make_engine, make_sessionmaker
from app.main import create_app
from app.settings import Settings
from tests.signin import station_client

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StorageBenchConfig:
    trial_s: float = 20.0  # the measured trial: 20 s, about 20 000 samples
    a3_subject_samples: int = 3_600_000  # issue 14: about an hour of trials, captures and practice at 1 kHz
    goal_bytes: float = 48.0


def _wait(predicate, timeout: float) -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("station not ready")
        time.sleep(0.05)


def _record_trials(config: StorageBenchConfig) -> dict[str, list[tuple]]:
    settings = Settings(data_dir=Path(tempfile.mkdtemp()), viser_port=0, _env_file=None)
    rng = np.random.default_rng(14)
    with station_client(create_app(settings)) as client:
        _wait(lambda: client.get("/api/health").json()["link"]["connected"], 15)
        _wait(lambda: client.get("/api/pedal/latest").json()["tared_from"] == "auto", 10)
        study = client.post("/api/studies", json={"name": f"bench {time.monotonic_ns()}"}).json()
        sid = client.post(f"/api/studies/{study['id']}/subjects", json={"code": "B01", "sex": "male"}).json()["id"]
        trials = {}
        recorder = client.app.state.recorder
        handed: list = []
        accept = recorder.record_sample

        def keep(sample):  # what the loop hands over, before the recorder stores it
            handed.append(sample)
            return accept(sample)

        recorder.record_sample = keep

        wire = client.post(f"/api/subjects/{sid}/trials", json={"task": "wire", "interface": "pedal",
                                                                 "phase": "task"}).json()["id"]
        client.post(f"/api/trials/{wire}/run", json={"wire_path": "w120x70", "start_plate": "a"})
        t0 = time.monotonic()
        while time.monotonic() - t0 < config.trial_s:  # a foot that keeps moving: a new push every 0.4 s
            fx, fy = rng.uniform(-8, 8, 2)
            client.put("/api/virtual/foot", json={"fx": float(fx), "fy": float(fy), "m": float(rng.uniform(-0.3, 0.3))})
            time.sleep(0.4)
        client.put("/api/virtual/foot", json={})
        client.post(f"/api/trials/{wire}/interrupt", json={"reason": "benchmark"})
        trials["pedal"] = wire

        peg = client.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                                "phase": "task", "arrangement_index": 1}).json()["id"]
        client.put("/api/virtual/buttons", json={"mask": 0})
        client.post(f"/api/trials/{peg}/run", json={})
        t0 = time.monotonic()
        masks = (RIGHT, 0, LEFT, UP, 0, FORWARD, RIGHT | UP, DOWN)
        k = 0
        while time.monotonic() - t0 < config.trial_s:
            client.put("/api/virtual/buttons", json={"mask": masks[k % len(masks)]})
            k += 1
            time.sleep(0.3)
        client.put("/api/virtual/buttons", json={"mask": 0})
        client.post(f"/api/trials/{peg}/interrupt", json={"reason": "benchmark"})
        trials["buttons"] = peg

        recorder.flush(30)
        rows = [sample_to_tuple(sample) for sample in handed]
        return {kind: [row[2:] for row in rows if row[0] == tid] for kind, tid in trials.items()}


def _file_bytes(path: Path) -> int:
    with sqlite3.connect(path) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return path.stat().st_size


ROW_TABLE = (
    "CREATE TABLE samples (id INTEGER PRIMARY KEY, trial_id INTEGER, capture_id INTEGER, t_ns BIGINT NOT NULL, "
    "seq BIGINT NOT NULL, " + ", ".join(
        f"{n} {'INTEGER' if n in ('buttons_mask', 'speed_level') or n[0] == 'c' else 'FLOAT'}"
        for n in SAMPLE_FIELDS[2:]) + ")"
)


def _rows_bytes(samples: list[tuple], directory: Path) -> int:
    """A row per sample, as migration 0003 left the samples table (same columns, same two indexes)."""
    path = directory / "rows.db"
    with sqlite3.connect(path) as c:
        c.execute("PRAGMA journal_mode=WAL")
        c.execute(ROW_TABLE)
        c.execute("CREATE INDEX ix_samples_trial_id_t_ns ON samples (trial_id, t_ns)")
        c.execute("CREATE INDEX ix_samples_capture_id_t_ns ON samples (capture_id, t_ns)")
    empty = _file_bytes(path)
    names = ["trial_id", *SAMPLE_FIELDS]
    rows = [(1, *(None if v is None else float(v) if i > 1 else int(v) for i, v in enumerate(values)))
            for values in samples]
    with sqlite3.connect(path) as c:
        c.executemany(f"INSERT INTO samples ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})", rows)
    return _file_bytes(path) - empty


def _blocks_bytes(samples: list[tuple], directory: Path, *, float_width: int) -> tuple[int, float]:
    """Blocks, written by the station's recorder into a database migrated to head; and its rate."""
    path = directory / f"blocks{float_width}.db"
    url = f"sqlite:///{path}"
    upgrade_to_head(url)
    empty = _file_bytes(path)
    records = [dict(zip(SAMPLE_FIELDS, values, strict=True)) for values in samples]
    engine = make_engine(url)
    recorder = Recorder(make_sessionmaker(engine), config=RecorderConfig(float_width=float_width)).start()
    t0 = time.perf_counter()
    recorder.record_samples(records)
    recorder.stop()
    rate = len(records) / (time.perf_counter() - t0)
    engine.dispose()
    return _file_bytes(path) - empty, rate


def main(config: StorageBenchConfig | None = None) -> None:
    config = config or StorageBenchConfig()
    trials = _record_trials(config)
    for kind, samples in trials.items():
        n = len(samples)
        directory = Path(tempfile.mkdtemp())
        rows = _rows_bytes(samples, directory) / n
        (b32, rate32), (b64, _) = (_blocks_bytes(samples, directory, float_width=w) for w in (4, 8))
        per32, per64 = b32 / n, b64 / n
        subject_mb = per32 * config.a3_subject_samples / 1e6
        print(f"{kind} trial, {n} samples ({config.trial_s:.0f} s):")
        print(f"  row per sample      {rows:7.1f} B/sample")
        print(f"  blocks, float32     {per32:7.1f} B/sample  ({rows / per32:.1f}x less; goal <= "
              f"{config.goal_bytes:.0f}: {'met' if per32 <= config.goal_bytes else 'NOT met'}); "
              f"recorder {rate32:,.0f} samples/s")
        print(f"  blocks, float64     {per64:7.1f} B/sample  ({rows / per64:.1f}x less; the migration's, lossless)")
        print(f"  an A3 subject ({config.a3_subject_samples / 1e6:.1f} M samples): {subject_mb:.0f} MB in blocks, "
              f"{rows * config.a3_subject_samples / 1e6:.0f} MB as rows")
        assert math.isfinite(per32)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
