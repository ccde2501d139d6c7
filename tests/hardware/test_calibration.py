"""Calibration file and host-side tare (SPEC §2, §5): counts <-> newtons, versioning, tare at rest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hardware.pedal import (
    DEFAULT_GEOMETRY,
    Calibration,
    CalibrationError,
    FootWrench,
    Tare,
    command_from_tared,
    equilibrium,
)
from hardware.pedal.calibration import ADC_MAX, CHANNELS, DEFAULT_CALIBRATION_PATH

LW1025_25_FULL_SCALE_N = 25 * 4.448222  # 25 lbf


def test_shipped_file_is_plausible_for_the_amplified_lw1025() -> None:
    cal = Calibration.default()
    assert cal.version == 1
    assert cal.channels == CHANNELS == ("F1", "F2", "F3", "F4", "F5", "F6", "F7", "F8")
    assert DEFAULT_CALIBRATION_PATH.name == "pedal_v1.json"
    assert np.all((cal.offset_counts >= 30) & (cal.offset_counts <= 60))
    # About 0-60 N across the 10-bit ADC, below the cell's own 111 N full scale.
    assert np.all((cal.full_scale_n > 55) & (cal.full_scale_n < 65))
    assert np.all(cal.full_scale_n < LW1025_25_FULL_SCALE_N)
    assert len(set(cal.newtons_per_count.tolist())) == 8  # every channel calibrated on its own
    # The rest and stop loads of the model fit inside the span.
    assert np.all(cal.full_scale_n > DEFAULT_GEOMETRY.rest_forces_n + 12.5)


def test_counts_newtons_round_trip() -> None:
    cal = Calibration.default()
    counts = np.tile(np.arange(ADC_MAX + 1)[:, None], (1, 8))
    np.testing.assert_array_equal(cal.to_counts(cal.to_newtons(counts)), counts)
    np.testing.assert_allclose(cal.to_newtons(cal.offset_counts), 0.0, atol=1e-12)
    one_count_up = cal.to_newtons(cal.offset_counts + 1)
    np.testing.assert_allclose(one_count_up, cal.newtons_per_count)


def test_to_counts_rounds_and_clips_to_the_adc() -> None:
    cal = Calibration.default()
    low = cal.to_counts(np.full(8, -100.0))
    high = cal.to_counts(np.full(8, 1000.0))
    assert low.dtype.kind == "i" and np.all(low == 0) and np.all(high == ADC_MAX)
    near = cal.to_newtons(cal.offset_counts + 10) + 0.4 * cal.newtons_per_count
    np.testing.assert_array_equal(cal.to_counts(near), cal.offset_counts + 10)
    with pytest.raises(ValueError, match="8"):
        cal.to_counts(np.zeros(7))


def write(path: Path, **changes: object) -> Path:
    data = json.loads(DEFAULT_CALIBRATION_PATH.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))
    return path


def test_unknown_version_and_bad_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"version 2 is not supported") as err:
        Calibration.load(write(tmp_path / "v2.json", version=2))
    assert "v2.json" in str(err.value)
    with pytest.raises(CalibrationError, match="one per channel"):
        Calibration.load(write(tmp_path / "seven.json", offset_counts=[40.0] * 7))
    with pytest.raises(CalibrationError, match="channels"):
        Calibration.load(write(tmp_path / "names.json", channels=[f"F{i}" for i in range(1, 10)]))
    with pytest.raises(CalibrationError, match="positive"):
        Calibration.load(write(tmp_path / "gain.json", newtons_per_count=[0.06] * 7 + [0.0]))
    with pytest.raises(CalibrationError, match="missing"):
        Calibration.from_dict({"version": 1}, source="inline")
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="broken.json: not valid JSON"):
        Calibration.load(bad)
    with pytest.raises(CalibrationError, match="cannot read"):
        Calibration.load(tmp_path / "absent.json")


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    cal = Calibration.default()
    out = tmp_path / "copy.json"
    cal.save(out)
    again = Calibration.load(out)
    np.testing.assert_array_equal(again.offset_counts, cal.offset_counts)
    np.testing.assert_array_equal(again.newtons_per_count, cal.newtons_per_count)


def test_tare_is_zero_at_rest_and_tracks_deviations() -> None:
    cal = Calibration.default()
    rng = np.random.default_rng(7)
    rest = cal.to_counts(DEFAULT_GEOMETRY.rest_forces_n)
    noisy = rest + rng.integers(-2, 3, size=(500, 8))
    tare = Tare.from_counts(noisy, cal)
    assert tare.samples == 500
    np.testing.assert_allclose(tare.tared(tare.rest_counts), 0.0, atol=1e-12)
    np.testing.assert_allclose(tare.tared(noisy).mean(axis=0), 0.0, atol=1e-12)
    # The rest reading is the preload, to within the quantisation of one count and the noise.
    np.testing.assert_allclose(tare.rest_newtons, DEFAULT_GEOMETRY.rest_forces_n, atol=2 * cal.newtons_per_count.max())
    # A push seen through counts -> tare -> statics recovers the push to within quantisation.
    eq = equilibrium(FootWrench(fx_n=3.0))
    command = command_from_tared(tare.tared(cal.to_counts(eq.forces8)))
    assert command[0] == pytest.approx(3.0, abs=0.35)
    with pytest.raises(ValueError, match="rest counts"):
        Tare.from_counts(np.zeros((0, 8)), cal)
