"""Subject-specific mappings from the pedal's 8 load cells to the command (Fx, Fy, Fz, M) (Ch. 4).

Zero regions, the statics model, global and local ICA, kNN, the Tables 5/6 accuracy, labelled CSV
recordings, synthetic subjects and the Chapter 4 report. Pure numpy / scikit-learn; the mechanics come
from hardware.pedal. Command line: `python -m app.mapping {fit,evaluate,apply,synth,report}`.
"""

from __future__ import annotations

from app.mapping.accuracy import AccuracyTable, accuracy_table, count_trial, crosstalk_ratio
from app.mapping.directions import (
    ALL_DIRECTIONS,
    DIAGONAL_DIRECTIONS,
    PATTERNS,
    REST,
    SIGNALS,
    SINGLE_DIRECTIONS,
)
from app.mapping.fit import FitConfig, FitError, evaluate_mapping, fit_mapping
from app.mapping.model import METHODS, FittedMapping, Method, ModelError
from app.mapping.recordings import Recording, RecordingError, read_recording, write_commands, write_recording
from app.mapping.zero import ZeroRegionConfig, ZeroRegions, fit_zero_regions

__all__ = [
    "ALL_DIRECTIONS",
    "DIAGONAL_DIRECTIONS",
    "METHODS",
    "PATTERNS",
    "REST",
    "SIGNALS",
    "SINGLE_DIRECTIONS",
    "AccuracyTable",
    "FitConfig",
    "FitError",
    "FittedMapping",
    "Method",
    "ModelError",
    "Recording",
    "RecordingError",
    "ZeroRegionConfig",
    "ZeroRegions",
    "accuracy_table",
    "count_trial",
    "crosstalk_ratio",
    "evaluate_mapping",
    "fit_mapping",
    "fit_zero_regions",
    "read_recording",
    "write_commands",
    "write_recording",
]
