"""The block codec (app/db/blocks.py): pure bytes in, arrays out, every stored value back bit for bit."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from app.db.blocks import FLOAT_COLUMNS, INT_COLUMNS, SAMPLE_FIELDS, VALUE_COLUMNS, decode_block, encode_block


def _block(n: int = 100, *, seed: int = 3) -> dict[str, np.ndarray]:
    """A pedal block: 10-bit counts, newtons a gain times them (few distinct values), smooth joints."""
    rng = np.random.default_rng(seed)
    columns = {"t_ns": 10**15 + np.cumsum(rng.integers(900_000, 1_100_000, n)), "seq": np.arange(n) - 1}
    for name in VALUE_COLUMNS:
        columns[name] = np.full(n, np.nan)
    for i in range(1, 9):
        columns[f"c{i}"] = rng.integers(0, 1024, n).astype(float)
        columns[f"n{i}"] = (columns[f"c{i}"] - 512) * 0.0137  # up to 100 distinct: the XOR path
    columns["n8"] = np.round(columns["n8"] / 3)  # few distinct: the dictionary path
    for i in range(1, 7):
        columns[f"j{i}"] = np.cumsum(rng.normal(0, 1e-3, n)) / 3
    columns["cmd_vx"] = np.where(np.arange(n) % 2 == 0, -0.0, 0.0)  # signed zeros in a dictionary
    columns["cmd_vy"][::3] = 12.5  # partly empty
    return columns


@pytest.mark.parametrize("width", [4, 8])
def test_a_block_reads_back_bit_for_bit_at_its_width(width: int) -> None:
    columns = _block()
    out = decode_block(encode_block(columns, float_width=width))
    stored = np.float32 if width == 4 else np.float64
    for name in SAMPLE_FIELDS:
        want = np.asarray(columns[name])
        if name in FLOAT_COLUMNS:
            want = want.astype(stored).astype(np.float64)
        got = out[name]
        assert np.array_equal(np.isnan(got), np.isnan(want)), name
        keep = ~np.isnan(want)
        assert np.array_equal(got[keep].view(np.uint64), want[keep].view(np.uint64)), name  # -0.0 too
    assert np.signbit(out["cmd_vx"][0]) and not np.signbit(out["cmd_vx"][1])
    assert out["t_ns"].dtype == np.int64 and out["t_ns"].tolist() == columns["t_ns"].tolist()


def test_ns_stamps_are_exact_beyond_a_float64s_53_bits() -> None:
    columns = _block(5)
    columns["t_ns"] = np.array([2**62 + k for k in (0, 1, 3, 2, 7)], np.int64)  # and out of order
    assert decode_block(encode_block(columns))["t_ns"].tolist() == columns["t_ns"].tolist()


def test_a_block_is_a_few_tens_of_bytes_a_sample_and_empty_columns_cost_nothing() -> None:
    columns = _block()
    size = len(encode_block(columns))
    raw = 100 * 8 * (2 + len(VALUE_COLUMNS))  # the same samples as float64/int64, uncompressed
    assert size < raw / 4
    empty = {name: (v if name in ("t_ns", "seq") else np.full(100, np.nan)) for name, v in columns.items()}
    assert len(encode_block(empty)) < 0.1 * size


def test_a_fractional_integer_and_a_length_mismatch_are_refused() -> None:
    columns = _block(10)
    columns[INT_COLUMNS[2]] = columns[INT_COLUMNS[2]] + 0.5
    with pytest.raises(ValueError, match="non-integer"):
        encode_block(columns)
    columns = _block(10)
    columns["j1"] = columns["j1"][:9]
    with pytest.raises(ValueError, match="j1 has 9 values"):
        encode_block(columns)


def test_an_unknown_format_version_is_refused_not_misread() -> None:
    raw = bytearray(zlib.decompress(encode_block(_block(10))))
    raw[0] = 99
    with pytest.raises(ValueError, match="format 99"):
        decode_block(zlib.compress(bytes(raw)))


def test_tared_newtons_linear_in_their_counts_cost_a_few_bytes_a_block() -> None:
    """SPEC section 3: counts become newtons by a linear calibration; the block stores the line."""
    columns = _block()
    rng = np.random.default_rng(5)
    linear = len(encode_block(columns))
    for i in range(1, 8):  # the same magnitudes, no longer a function of the counts
        columns[f"n{i}"] = columns[f"n{i}"] + rng.normal(0, 0.01, 100)
    assert linear < len(encode_block(columns)) - 7 * 100  # more than a byte a sample a cell saved
