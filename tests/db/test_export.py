"""The export reproduces every recorded value (tables as CSV, samples as CSV and Parquet), keeps ids
across files, and is formula-safe."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import zipfile

import numpy as np
import pyarrow.parquet as pq
from sqlalchemy import select

from app.db import export
from app.db.blocks import read_samples
from app.db.models import (
    CalibrationCapture,
    Event,
    MappingAccuracy,
    MappingModel,
    QuestionnaireAnswer,
    Trial,
    utcnow,
)
from app.db.recorder import Recorder, SampleRecord

NASTY_TEXTS = ["=HYPERLINK(\"http://x\")", "+1+2", "-1.5", "@SUM(A1)", "\tTab", "\rCR", "Zoë ✓, \"quoted\"\nline"]


def _sent(trial_id: int, seq: int) -> SampleRecord:
    return SampleRecord(
        t_ns=123_456_789_000 + seq, seq=seq, trial_id=trial_id, counts=tuple(range(seq, seq + 8)),
        newtons=tuple(-1.5 + k / 3 + seq / 7 for k in range(8)), signal=(0.1, -0.2, 1e-9, -7e5),
        pose=(300.0 + seq / 9, -2.0, 400.5, -3.0), joints=(0.0, -0.1, 0.2, -0.3, 0.4, -0.5))


def _populate(session_factory, subject_id: int, make_trial) -> int:
    trial_id = make_trial(subject_id)
    with session_factory() as session:
        trial = session.get(Trial, trial_id)
        trial.status, trial.completion_time_s = "completed", 73.625
        trial.collisions_count, trial.collisions_duration_s = 3, 1.0625
        trial.ended_at = utcnow()
        for k, text in enumerate(NASTY_TEXTS):
            session.add(Event(subject_id=subject_id, trial_id=trial_id, type="note", source="experimenter",
                              t_ns=2**62 + k, payload={"text": text}, idempotency_key=f"k{k}"))
        model = MappingModel(subject_id=subject_id, method="global_ica", model={"W": [[1.0, -0.5]]}, active=True)
        model.accuracy = [MappingAccuracy(direction="F", n_samples=300, n_correct=291, accuracy=0.97,
                                          mean_error_rad=-0.0123),
                          MappingAccuracy(direction="TU", n_samples=300, n_correct=255, accuracy=0.85,
                                          mean_error_rad=None)]
        session.add(model)
        session.add(QuestionnaireAnswer(subject_id=subject_id, interface="pedal", q1=5, q2=4, q3=3, q4=2,
                                        q4_text=NASTY_TEXTS[0], q5=1, q6=3))
        session.commit()
    with Recorder(session_factory) as recorder:
        for seq in range(1_200):
            recorder.record_sample(_sent(trial_id, seq))
    return trial_id


def _parse(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text, newline="")))


def _cell_to_value(cell: str, original: object) -> object:
    """Read a CSV cell back into the type of the database value it came from."""
    if cell == "":
        return None
    if isinstance(original, bool):
        return cell == "true"
    if isinstance(original, int):
        return int(cell)
    if isinstance(original, float):
        return float(cell)
    if isinstance(original, dt.datetime):
        return dt.datetime.fromisoformat(cell)
    if isinstance(original, dict | list):
        return json.loads(cell)
    return cell[1:] if cell.startswith("'") and cell[1:].startswith(export.FORMULA_PREFIXES) else cell


def test_every_table_round_trips_exactly(engine, session_factory, subject_id, make_trial) -> None:
    _populate(session_factory, subject_id, make_trial)
    for name in export.TABLE_NAMES:
        table, _entries = export.EXPORTS[name]
        parsed = _parse("".join(export.iter_csv(engine, name)))
        with engine.connect() as connection:
            rows = connection.execute(select(table).order_by(table.c.id)).mappings().all()
        assert len(parsed) == len(rows), name
        for got, want in zip(parsed, rows, strict=True):
            # a subject's records without a site column of their own carry the subject's (multi-site)
            joined = ["site"] if name in export.SUBJECT_SITE else []
            assert list(got) == [c.name for c in table.columns] + joined
            if joined:
                assert got["site"] == "local"  # one station, no STATION_SITE
            for column, value in want.items():
                assert _cell_to_value(got[column], value) == value, (name, column)


def test_text_that_looks_like_a_formula_is_neutralised_but_numbers_are_not(engine, session_factory, subject_id,
                                                                           make_trial) -> None:
    _populate(session_factory, subject_id, make_trial)
    events = _parse("".join(export.iter_csv(engine, "events")))
    payload_cells = [e["payload"] for e in events]
    assert all(not cell.startswith(("=", "+", "-", "@", "\t", "\r")) for cell in payload_cells)
    notes = _parse("".join(export.iter_csv(engine, "questionnaires")))
    assert notes[0]["q4_text"] == "'" + NASTY_TEXTS[0]
    for text in NASTY_TEXTS:
        expected = text if not text.startswith(export.FORMULA_PREFIXES) else "'" + text
        assert export.format_cell(text) == expected
    accuracy = _parse("".join(export.iter_csv(engine, "mapping_accuracy")))
    assert accuracy[0]["mean_error_rad"] == "-0.0123"  # a negative number stays a number
    samples = _parse("".join(export.iter_csv(engine, "samples")))
    assert samples[0]["n1"] == "-1.5" and samples[0]["signal_m"] == "-700000.0"


def test_ids_are_the_same_across_files(engine, session_factory, subject_id, make_trial) -> None:
    trial_id = _populate(session_factory, subject_id, make_trial)
    subjects = _parse("".join(export.iter_csv(engine, "subjects")))
    trials = _parse("".join(export.iter_csv(engine, "trials")))
    samples = _parse("".join(export.iter_csv(engine, "samples")))
    accuracy = _parse("".join(export.iter_csv(engine, "mapping_accuracy")))
    models = _parse("".join(export.iter_csv(engine, "mapping_models")))
    assert [s["id"] for s in subjects] == [str(subject_id)]
    assert [t["subject_id"] for t in trials] == [str(subject_id)]
    assert {s["trial_id"] for s in samples} == {str(trial_id)}
    assert {a["model_id"] for a in accuracy} == {m["id"] for m in models}


def test_the_csv_is_streamed_in_pieces(engine, session_factory, subject_id, make_trial) -> None:
    _populate(session_factory, subject_id, make_trial)
    config = export.ExportConfig(rows_per_fetch=100, rows_per_chunk=100)
    chunks = list(export.iter_csv(engine, "samples", config=config))
    assert len(chunks) >= 1_200 // 100  # one piece per 100 rows, never the whole table at once
    assert max(len(c) for c in chunks) < len("".join(chunks)) / 5


def test_zip_holds_every_file_and_a_complete_codebook(engine, session_factory, subject_id, make_trial) -> None:
    trial_id = _populate(session_factory, subject_id, make_trial)
    pieces = list(export.iter_zip(engine, config=export.ExportConfig(rows_per_fetch=100, rows_per_chunk=100)))
    assert len(pieces) > len(export.EXPORT_NAMES) + 1  # written and handed out piece by piece
    data = b"".join(pieces)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        assert archive.testzip() is None
        names = archive.namelist()
        # the tables as CSV; the samples as Parquet, one file per trial (the all-samples CSV is by route)
        assert names == ["codebook.csv", *[f"{n}.csv" for n in export.TABLE_NAMES],
                         f"samples/trial_{trial_id}.parquet"]
        for name in export.TABLE_NAMES:
            assert archive.read(f"{name}.csv").decode("utf-8") == "".join(export.iter_csv(engine, name))
        codebook = _parse(archive.read("codebook.csv").decode("utf-8"))
        parquet = pq.read_table(io.BytesIO(archive.read(f"samples/trial_{trial_id}.parquet")))
    described = {(row["file"], row["column"]) for row in codebook}
    for name in export.TABLE_NAMES:
        table, _ = export.EXPORTS[name]
        for column in table.columns:
            assert (f"{name}.csv", column.name) in described
    samples_csv = _parse("".join(export.iter_csv(engine, "samples")))
    for column in samples_csv[0]:
        assert ("samples.csv", column) in described
    for column in parquet.column_names:
        assert (export.PARQUET_CODEBOOK_FILE, column) in described
    units = {(row["file"], row["column"]): row["unit"] for row in codebook}
    assert units[("samples.csv", "n1")] == "N" and units[("samples.csv", "tool_x")] == "mm"
    assert units[("samples.csv", "j1")] == "rad" and units[("trials.csv", "completion_time_s")] == "s"
    for required in ("subjects", "schedule", "trials", "events", "questionnaires", "dominant_leg",
                     "mapping_accuracy", "samples"):
        assert required in export.EXPORT_NAMES


def test_samples_keep_full_precision(engine, session_factory, subject_id, make_trial) -> None:
    trial_id = _populate(session_factory, subject_id, make_trial)
    with session_factory() as session:
        stored = read_samples(session, trial_id=trial_id)["n2"].tolist()
    exported = [float(r["n2"]) for r in _parse("".join(export.iter_csv(engine, "samples")))]
    assert exported == stored  # the CSV writes the value stored, every digit of it


def _f32(value: float) -> float:
    return float(np.float32(value))  # the recorder stores floats as float32 (app/db/blocks.py)


def test_the_parquet_export_holds_every_value_the_loop_recorded(engine, session_factory, subject_id,
                                                                make_trial) -> None:
    trial_id = make_trial(subject_id)
    with session_factory() as session:
        capture = CalibrationCapture(subject_id=subject_id, interface="buttons", direction="round", repetition=1,
                                     status="completed", started_ns=1, ended_ns=2)
        session.add(capture)
        session.commit()
        capture_id = capture.id
    # a pedal trial's ticks, sent out of time order once (a late frame), and a button capture's frames
    sent = [_sent(trial_id, seq) for seq in range(2_345)]
    sent[10], sent[11] = sent[11], sent[10]
    buttons = [SampleRecord(t_ns=5_000 + k, seq=k, buttons=(k % 64, None), capture_id=capture_id)
               for k in range(700)]
    practice = [SampleRecord(t_ns=9_000 + k, seq=k, buttons=(1, 2)) for k in range(150)]  # neither
    with Recorder(session_factory) as recorder:
        recorder.record_samples(sent)
        recorder.record_samples(buttons)
        recorder.record_samples(practice)
    config = export.ExportConfig(samples_per_row_group=1_000)  # several row groups
    table = pq.read_table(io.BytesIO(b"".join(export.iter_parquet(engine, trial_id=trial_id, config=config))))
    assert pq.ParquetFile(io.BytesIO(b"".join(export.iter_parquet(engine, trial_id=trial_id,
                                                                  config=config)))).num_row_groups == 3
    got = table.to_pylist()
    want = sorted(sent, key=lambda s: s.t_ns)
    assert len(got) == len(want)
    for row, s in zip(got, want, strict=True):
        assert (row["trial_id"], row["capture_id"], row["t_ns"], row["seq"]) == (trial_id, None, s.t_ns, s.seq)
        assert [row[f"c{i}"] for i in range(1, 9)] == list(s.counts)
        assert [row[f"n{i}"] for i in range(1, 9)] == [_f32(v) for v in s.newtons]
        assert [row[c] for c in ("signal_fx", "signal_fy", "signal_fz", "signal_m")] == [_f32(v) for v in s.signal]
        assert [row[c] for c in ("tool_x", "tool_y", "tool_z", "tool_yaw")] == [_f32(v) for v in s.pose]
        assert [row[f"j{i}"] for i in range(1, 7)] == [_f32(v) for v in s.joints]
        assert row["buttons_mask"] is None and row["cmd_vx"] is None  # not recorded: null, not 0
    # the codebook's units and meanings travel with the file
    schema = table.schema
    assert schema.field("n1").metadata[b"unit"] == b"N"
    assert schema.field("tool_x").metadata[b"unit"] == b"mm" and schema.field("j1").metadata[b"unit"] == b"rad"
    assert json.loads(schema.metadata[b"codebook"])["cmd_wz"]["unit"] == "rad/s"
    assert str(schema.field("c1").type) == "int32" and str(schema.field("t_ns").type) == "int64"

    frames = pq.read_table(io.BytesIO(b"".join(export.iter_parquet(engine, capture_id=capture_id)))).to_pylist()
    assert [(r["t_ns"], r["seq"], r["buttons_mask"], r["speed_level"], r["c1"]) for r in frames] == [
        (s.t_ns, s.seq, s.buttons[0], None, None) for s in buttons]

    with zipfile.ZipFile(io.BytesIO(b"".join(export.iter_zip(engine)))) as archive:
        names = [n for n in archive.namelist() if n.endswith(".parquet")]
        assert names == [f"samples/trial_{trial_id}.parquet", f"samples/capture_{capture_id}.parquet",
                         "samples/unassigned.parquet"]
        free = pq.read_table(io.BytesIO(archive.read("samples/unassigned.parquet"))).to_pylist()
        zipped = pq.read_table(io.BytesIO(archive.read(f"samples/trial_{trial_id}.parquet")))
    assert zipped.equals(table)
    assert [(r["t_ns"], r["buttons_mask"], r["speed_level"], r["trial_id"]) for r in free] == [
        (s.t_ns, 1, 2, None) for s in practice]
