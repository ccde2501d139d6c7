"""Per-tick samples stored as blocks: one row per ~100 ms of one trial or capture, columns compressed.

Why: a row per sample cost 276 bytes in SQLite (issue 14), about 1 GB per A3 subject. A block row holds
every column of its samples as a typed array, delta- (integers) or XOR- (floats) coded against the
previous sample, byte-shuffled so equal high bytes line up, then zlib-compressed: a few tens of bytes a
sample, in the same database (SQLite and PostgreSQL alike), so crash recovery and multi-site keep working.

A float column with few distinct values in a block (tared newtons: a 10-bit count times a gain; a
command held still) is stored as its distinct values plus an index per sample, delta-coded.

The payload is pure bytes in, arrays out (:func:`encode_block`, :func:`decode_block`), tested without a
database. Its first byte is a format version, so a block written today is read by every later version.

Values: integers (t_ns, seq, buttons, counts) are exact. Floats are stored at the width the block was
written with: float32 by the recorder (7 significant digits: 0.1 µm of a 500 mm pose, far below a
10-bit load cell's step), float64 by the migration from row-per-sample databases (nothing recorded
before is changed). Reading returns float64 either way; an empty value (NULL) reads as NaN.

Reading: :func:`read_samples` is the one function that returns a trial's or a capture's samples, a
numpy structured array (:data:`SAMPLE_DTYPE`) in time order; :func:`iter_blocks` streams them block by
block for exports that must keep memory flat.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Iterator, Sequence
from typing import Any, Literal

import numpy as np
from sqlalchemy import Connection, func, select
from sqlalchemy.orm import Session

from app.db.models import (
    SAMPLE_BUTTON_COLUMNS,
    SAMPLE_COMMAND_COLUMNS,
    SAMPLE_COUNT_COLUMNS,
    SAMPLE_JOINT_COLUMNS,
    SAMPLE_NEWTON_COLUMNS,
    SAMPLE_POSE_COLUMNS,
    SAMPLE_SIGNAL_COLUMNS,
    SampleBlock,
)

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
# Columns whose values are integers (never fractional), in block order after t_ns and seq.
INT_COLUMNS: tuple[str, ...] = (*SAMPLE_BUTTON_COLUMNS, *SAMPLE_COUNT_COLUMNS)
FLOAT_COLUMNS: tuple[str, ...] = (
    *SAMPLE_NEWTON_COLUMNS, *SAMPLE_SIGNAL_COLUMNS, *SAMPLE_COMMAND_COLUMNS, *SAMPLE_POSE_COLUMNS,
    *SAMPLE_JOINT_COLUMNS,
)
VALUE_COLUMNS: tuple[str, ...] = (*INT_COLUMNS, *FLOAT_COLUMNS)
# The columns of one sample, as read: time and frame number, then every recorded value.
SAMPLE_FIELDS: tuple[str, ...] = ("t_ns", "seq", *VALUE_COLUMNS)
SAMPLE_DTYPE = np.dtype([("t_ns", "<i8"), ("seq", "<i8"), *((c, "<f8") for c in VALUE_COLUMNS)])
FloatWidth = Literal[4, 8]
# Block header: version, float width, sample count, columns with any value, columns with some NULLs,
# float columns stored as distinct values and indexes.
_HEADER = struct.Struct("<BBIQQQ")
# At most this many distinct values: an index delta then fits a signed byte.
_DICTIONARY_MAX = 32
_ZLIB_LEVEL = 6  # level 9 saves under 2% more on samples and costs twice the time


def _shuffle(data: np.ndarray) -> bytes:
    """Byte planes of a 1-D array: all first bytes, then all second bytes... (equal high bytes line up)."""
    return np.ascontiguousarray(data).view(np.uint8).reshape(len(data), data.itemsize).T.tobytes()


def _unshuffle(raw: bytes, n: int, dtype: np.dtype) -> np.ndarray:
    return np.frombuffer(raw, np.uint8).reshape(dtype.itemsize, n).T.copy().view(dtype).reshape(n)


def _delta(values: np.ndarray) -> np.ndarray:
    out = values.copy()
    out[1:] = values[1:] - values[:-1]
    return out


def _xor_previous(bits: np.ndarray) -> np.ndarray:
    out = bits.copy()
    out[1:] ^= bits[:-1]
    return out


def _unxor(bits: np.ndarray) -> np.ndarray:
    return np.bitwise_xor.accumulate(bits)


def encode_block(columns: dict[str, np.ndarray], *, float_width: FloatWidth = 4) -> bytes:
    """Compress one block: ``columns`` maps every name of SAMPLE_FIELDS to an array of n values.

    t_ns and seq are int64 without NULLs; value columns are float arrays with NaN for NULL (integer
    columns' values must be whole numbers; a NaN among float values is stored as NULL).
    """
    t_ns = np.asarray(columns["t_ns"], np.int64)
    n = len(t_ns)
    seq = np.asarray(columns["seq"], np.int64)
    if len(seq) != n:
        raise ValueError(f"seq has {len(seq)} values, t_ns {n}")
    parts = [_shuffle(_delta(t_ns)), _shuffle(_delta(seq))]
    masks: list[bytes] = []
    present = partial = dictionary = 0
    floats: list[tuple[int, np.ndarray]] = []
    float_type = np.float32 if float_width == 4 else np.float64
    bits_type = np.uint32 if float_width == 4 else np.uint64
    for i, name in enumerate(VALUE_COLUMNS):
        values = np.asarray(columns[name], np.float64)
        if len(values) != n:
            raise ValueError(f"{name} has {len(values)} values, t_ns {n}")
        null = np.isnan(values)
        if null.all():
            continue  # absent: costs nothing
        present |= 1 << i
        if null.any():
            partial |= 1 << i
            masks.append(np.packbits(null).tobytes())
            values = np.where(null, 0.0, values)
        if name in INT_COLUMNS:
            ints = values.astype(np.int64)
            if not np.array_equal(ints, values):
                raise ValueError(f"{name} holds a non-integer value")
            parts.append(_shuffle(_delta(ints)))
        else:
            # bit patterns, not values: -0.0 stays -0.0 (and a dictionary keeps it apart from 0.0)
            floats.append((i, values.astype(float_type).view(bits_type)))
    if floats:
        # distinct values per column, all columns in one sort (VALUE_COLUMNS ends with the floats)
        ordered = np.sort(np.column_stack([bits for _, bits in floats]), axis=0)
        starts = np.vstack([np.ones((1, len(floats)), bool), ordered[1:] != ordered[:-1]])
        for k, ((i, bits), n_distinct) in enumerate(zip(floats, starts.sum(axis=0), strict=True)):
            if n_distinct <= _DICTIONARY_MAX:
                dictionary |= 1 << i
                distinct = ordered[starts[:, k], k]
                index = np.searchsorted(distinct, bits)
                parts.append(bytes([len(distinct)]) + distinct.tobytes() + _delta(index.astype(np.int8)).tobytes())
            else:
                parts.append(_shuffle(_xor_previous(bits)))
    header = _HEADER.pack(FORMAT_VERSION, float_width, n, present, partial, dictionary)
    return zlib.compress(header + b"".join(masks) + b"".join(parts), _ZLIB_LEVEL)


def decode_block(payload: bytes) -> np.ndarray:
    """The samples of one block, as SAMPLE_DTYPE rows in the order they were written."""
    raw = zlib.decompress(payload)
    version, float_width, n, present, partial, dictionary = _HEADER.unpack_from(raw)
    if version != FORMAT_VERSION:
        raise ValueError(f"sample block format {version} is not known (this station reads {FORMAT_VERSION})")
    out = np.empty(n, SAMPLE_DTYPE)
    offset = _HEADER.size
    mask_len = (n + 7) // 8
    nulls: dict[int, np.ndarray] = {}
    for i in range(len(VALUE_COLUMNS)):
        if partial >> i & 1:
            nulls[i] = np.unpackbits(np.frombuffer(raw, np.uint8, mask_len, offset), count=n).astype(bool)
            offset += mask_len
    i64 = np.dtype(np.int64)
    for name in ("t_ns", "seq"):
        out[name] = np.cumsum(_unshuffle(raw[offset:offset + 8 * n], n, i64))
        offset += 8 * n
    bits_dtype = np.dtype(np.uint32 if float_width == 4 else np.uint64)
    float_type = np.float32 if float_width == 4 else np.float64
    for i, name in enumerate(VALUE_COLUMNS):
        if not present >> i & 1:
            out[name] = np.nan
            continue
        if name in INT_COLUMNS:
            values = np.cumsum(_unshuffle(raw[offset:offset + 8 * n], n, i64)).astype(np.float64)
            offset += 8 * n
        elif dictionary >> i & 1:
            k = raw[offset]
            distinct = np.frombuffer(raw, bits_dtype, k, offset + 1)
            offset += 1 + k * bits_dtype.itemsize
            index = np.cumsum(np.frombuffer(raw, np.int8, n, offset), dtype=np.int64)
            offset += n
            values = distinct[index].view(float_type).astype(np.float64)
        else:
            size = bits_dtype.itemsize * n
            values = _unxor(_unshuffle(raw[offset:offset + size], n, bits_dtype)).view(float_type)
            values = values.astype(np.float64)
            offset += size
        if i in nulls:
            values[nulls[i]] = np.nan
        out[name] = values
    return out


def columns_from_rows(
    rows: Sequence[Sequence[Any]], *, fields: Sequence[str] = SAMPLE_FIELDS,
) -> dict[str, np.ndarray]:
    """Rows of values named by ``fields`` (None for NULL) as the column arrays :func:`encode_block` takes."""
    index = {name: i for i, name in enumerate(fields)}
    matrix = np.array(rows, np.float64).reshape(len(rows), len(fields))  # numpy reads None as NaN
    columns: dict[str, np.ndarray] = {}
    for name in SAMPLE_FIELDS:
        if name in ("t_ns", "seq"):
            # exact: an int64 ns stamp does not survive a float64 detour
            columns[name] = np.fromiter((row[index[name]] for row in rows), np.int64, len(rows))
        else:
            columns[name] = matrix[:, index[name]]
    return columns


def block_row(
    columns: dict[str, np.ndarray], *, trial_id: int | None, capture_id: int | None, float_width: FloatWidth = 4,
) -> dict[str, Any]:
    """The values of one ``sample_blocks`` row for these samples (of one trial or capture, or neither)."""
    t_ns = columns["t_ns"]
    return {
        "trial_id": trial_id, "capture_id": capture_id, "t0_ns": int(t_ns.min()), "t1_ns": int(t_ns.max()),
        "n": len(t_ns), "data": encode_block(columns, float_width=float_width),
    }


def _where(*, trial_id: int | None, capture_id: int | None) -> Any:
    if (trial_id is None) == (capture_id is None):
        raise ValueError("give exactly one of trial_id and capture_id")
    return SampleBlock.trial_id == trial_id if trial_id is not None else SampleBlock.capture_id == capture_id


def _group(trial_id: int | None, capture_id: int | None) -> list[Any]:
    """The blocks of exactly this (trial, capture) pair; None matches NULL."""
    return [SampleBlock.trial_id.is_(None) if trial_id is None else SampleBlock.trial_id == trial_id,
            SampleBlock.capture_id.is_(None) if capture_id is None else SampleBlock.capture_id == capture_id]


def iter_blocks(
    db: Session | Connection, *, trial_id: int | None = None, capture_id: int | None = None,
    unassigned: bool = False, blocks_per_fetch: int = 50,
) -> Iterator[np.ndarray]:
    """A trial's or capture's samples (``unassigned``: those of neither) block by block, blocks in the
    order of their first tick, samples in the order written. Memory: ``blocks_per_fetch`` blocks."""
    where = _group(None, None) if unassigned else [_where(trial_id=trial_id, capture_id=capture_id)]
    query = select(SampleBlock.data).where(*where).order_by(SampleBlock.t0_ns, SampleBlock.id)
    for (payload,) in db.execute(query.execution_options(yield_per=blocks_per_fetch)):
        yield decode_block(payload)


def iter_all_blocks(
    db: Session | Connection, *, blocks_per_fetch: int = 50,
) -> Iterator[tuple[int | None, int | None, np.ndarray]]:
    """Every block as (trial_id, capture_id, samples), in the order the blocks were written."""
    query = select(SampleBlock.trial_id, SampleBlock.capture_id, SampleBlock.data).order_by(SampleBlock.id)
    for trial_id, capture_id, payload in db.execute(query.execution_options(yield_per=blocks_per_fetch)):
        yield trial_id, capture_id, decode_block(payload)


def sample_groups(db: Session | Connection) -> list[tuple[int | None, int | None]]:
    """The (trial_id, capture_id) pairs that hold samples: trials first, then captures, then neither."""
    pairs = db.execute(select(SampleBlock.trial_id, SampleBlock.capture_id).distinct()).all()
    return sorted(((t, c) for t, c in pairs), key=lambda p: (p[0] is None, p[0] or 0, p[1] is None, p[1] or 0))


def read_samples(
    db: Session | Connection, *, trial_id: int | None = None, capture_id: int | None = None,
) -> np.ndarray:
    """Every sample of one trial or capture, SAMPLE_DTYPE, in time order (ties: frame order).

    The mapping fit, the replay, the analysis and the exports read samples through this function.
    """
    blocks = list(iter_blocks(db, trial_id=trial_id, capture_id=capture_id))
    if not blocks:
        return np.empty(0, SAMPLE_DTYPE)
    samples = np.concatenate(blocks)
    return samples[np.lexsort((samples["seq"], samples["t_ns"]))]  # stable: blocks may overlap in time


def count_samples(db: Session | Connection, *, trial_id: int | None = None, capture_id: int | None = None) -> int:
    """How many samples a trial or capture holds, without decoding them."""
    query = select(func.coalesce(func.sum(SampleBlock.n), 0)).where(
        _where(trial_id=trial_id, capture_id=capture_id))
    return int(db.execute(query).scalar_one())
