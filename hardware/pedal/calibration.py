"""Counts <-> newtons for the pedal's eight load cells, and the host-side tare (SPEC §5).

The pedal sends raw 10-bit ADC counts; the virtual pedal turns its modelled forces into counts and the
station turns counts back into newtons with the same per-channel linear calibration, kept in one
versioned JSON file (hardware/calibration/pedal_v1.json). Tare is done on the host: a batch of rest
samples gives each channel's rest reading, and tared newtons are deviations from it (0 at rest).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

__all__ = ["ADC_MAX", "CHANNELS", "DEFAULT_CALIBRATION_PATH", "SUPPORTED_VERSIONS", "Calibration", "CalibrationError", "Tare"]

CHANNELS: tuple[str, ...] = ("F1", "F2", "F3", "F4", "F5", "F6", "F7", "F8")
ADC_MAX = 1023  # Arduino Mega 2560 analogRead: 10 bits
SUPPORTED_VERSIONS = (1,)
DEFAULT_CALIBRATION_PATH = Path(__file__).resolve().parents[1] / "calibration" / "pedal_v1.json"


class CalibrationError(ValueError):
    """A calibration file or array that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Calibration:
    """Per-channel linear calibration: newtons = (counts - offset_counts) * newtons_per_count."""

    version: int
    channels: tuple[str, ...]
    offset_counts: np.ndarray  # (8,) counts read with no load on the cell (amplifier offset)
    newtons_per_count: np.ndarray  # (8,) cell sensitivity through the amplifier and the 10-bit ADC
    source: str = "<memory>"  # where it came from, for error messages and logs

    def __post_init__(self) -> None:
        where = self.source
        if self.version not in SUPPORTED_VERSIONS:
            raise CalibrationError(
                f"{where}: calibration version {self.version!r} is not supported (known: {SUPPORTED_VERSIONS})"
            )
        if tuple(self.channels) != CHANNELS:
            raise CalibrationError(f"{where}: channels must be {list(CHANNELS)}, got {list(self.channels)}")
        for name in ("offset_counts", "newtons_per_count"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (len(CHANNELS),):
                raise CalibrationError(
                    f"{where}: {name} needs {len(CHANNELS)} values (one per channel), got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise CalibrationError(f"{where}: {name} has non-finite values")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.newtons_per_count <= 0):
            raise CalibrationError(f"{where}: newtons_per_count must be positive on every channel")
        if np.any(self.offset_counts < 0) or np.any(self.offset_counts > ADC_MAX):
            raise CalibrationError(f"{where}: offset_counts must lie in 0..{ADC_MAX}")

    @classmethod
    def from_dict(cls, data: Any, *, source: str = "<memory>") -> Calibration:
        if not isinstance(data, dict):
            raise CalibrationError(f"{source}: expected a JSON object at the top level")
        missing = [key for key in ("version", "channels", "offset_counts", "newtons_per_count") if key not in data]
        if missing:
            raise CalibrationError(f"{source}: missing field(s) {missing}")
        version = data["version"]
        if not isinstance(version, int) or isinstance(version, bool):
            raise CalibrationError(f"{source}: version must be an integer, got {version!r}")
        if version not in SUPPORTED_VERSIONS:
            raise CalibrationError(
                f"{source}: calibration version {version} is not supported (known: {SUPPORTED_VERSIONS})"
            )
        try:
            offsets = np.asarray(data["offset_counts"], dtype=float)
            gains = np.asarray(data["newtons_per_count"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{source}: offset_counts and newtons_per_count must be numbers") from exc
        return cls(
            version=version,
            channels=tuple(data["channels"]),
            offset_counts=offsets,
            newtons_per_count=gains,
            source=source,
        )

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise CalibrationError(f"{path}: cannot read calibration file ({exc.strerror})") from exc
        except json.JSONDecodeError as exc:
            raise CalibrationError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno})") from exc
        return cls.from_dict(data, source=str(path))

    @classmethod
    def default(cls) -> Calibration:
        """The shipped calibration shared by the virtual pedal and the station."""
        return cls.load(DEFAULT_CALIBRATION_PATH)

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "channels": list(self.channels),
            "offset_counts": [float(v) for v in self.offset_counts],
            "newtons_per_count": [float(v) for v in self.newtons_per_count],
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    def to_newtons(self, counts: np.ndarray) -> np.ndarray:
        """Counts (..., 8) -> newtons (..., 8)."""
        counts = np.asarray(counts, dtype=float)
        if counts.shape[-1:] != (len(CHANNELS),):
            raise ValueError(f"counts must have shape (..., {len(CHANNELS)}), got {counts.shape}")
        return (counts - self.offset_counts) * self.newtons_per_count

    def to_counts(self, newtons: np.ndarray) -> np.ndarray:
        """Newtons (..., 8) -> the ADC's integer counts (..., 8): rounded and clipped to 0..1023."""
        newtons = np.asarray(newtons, dtype=float)
        if newtons.shape[-1:] != (len(CHANNELS),):
            raise ValueError(f"newtons must have shape (..., {len(CHANNELS)}), got {newtons.shape}")
        counts = np.rint(newtons / self.newtons_per_count + self.offset_counts)
        return np.clip(counts, 0, ADC_MAX).astype(np.int64)

    @property
    def full_scale_n(self) -> np.ndarray:
        """The largest force each channel can report before the ADC saturates."""
        return (ADC_MAX - self.offset_counts) * self.newtons_per_count


@dataclass(frozen=True)
class Tare:
    """Rest reading of each channel, taken on the host from a batch of samples at rest."""

    calibration: Calibration
    rest_counts: np.ndarray  # (8,) mean counts at rest (float: the mean of integer samples)
    rest_newtons: np.ndarray  # (8,) the same in newtons: preloads plus any cell/amplifier drift
    samples: int  # how many rest samples the tare averaged

    @classmethod
    def from_counts(cls, rest_counts: np.ndarray, calibration: Calibration) -> Tare:
        """Average a batch of rest samples (n, 8) (or one sample (8,)) into the rest reading."""
        batch = np.asarray(rest_counts, dtype=float)
        if batch.ndim == 1:
            batch = batch[None, :]
        if batch.ndim != 2 or batch.shape[1] != len(CHANNELS) or batch.shape[0] == 0:
            raise ValueError(f"rest counts must have shape (n, {len(CHANNELS)}) with n >= 1, got {batch.shape}")
        mean = batch.mean(axis=0)
        mean.setflags(write=False)
        rest_n = calibration.to_newtons(mean)
        rest_n.setflags(write=False)
        return cls(calibration=calibration, rest_counts=mean, rest_newtons=rest_n, samples=batch.shape[0])

    def tared(self, counts: np.ndarray) -> np.ndarray:
        """Counts (..., 8) -> tared newtons: deviation from the rest reading, 0 at rest."""
        return self.calibration.to_newtons(counts) - self.rest_newtons
