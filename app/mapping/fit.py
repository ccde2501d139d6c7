"""Fitting every Chapter 4 method on one subject's labelled calibration recording.

Training data are the subject's 8 single-direction trials (and REST, which the zero regions need):
the report fits its ICA models on them and tests on fresh single and diagonal trials (Fig. 30).

ICA choices, which the report leaves open:
- FastICA is fitted on every sample of the 8 single-direction trials (the REST trial is left out; it
  only feeds the zero regions and the rest point). Each trial's idle start and end keep the sources
  sparse (mostly 0, now and then large), the super-Gaussian shape FastICA's contrast looks for.
  Fitting on the active samples only (`ica_samples="active"`) was measured worse: on 4 synthetic
  subjects global ICA kept off-axis/on-axis RMS 1.03 (active) against 0.12 (all), statics 0.15.
- The command is W @ (F - F_rest): zero at home, not at the ICA data mean, because a rate law must
  see 0 when the foot rests.
- Each component is assigned to one of the signals by an optimal assignment (Hungarian,
  scipy.optimize.linear_sum_assignment) on the score s[c, k] = (mean of component c over the holds of
  the + pole of signal k - mean over the holds of its - pole) / 2, normalised by the component's spread
  over all holds. The sign is that of the score; the scale makes the median |component| over those
  holds equal to the median |statics signal| over the same holds, so the ICA output is approximately
  in N / N*m.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from app.mapping.accuracy import AccuracyTable, accuracy_table
from app.mapping.directions import PATTERNS, REST, SIGNALS, SINGLE_DIRECTIONS
from app.mapping.model import KNN_METHODS, FittedMapping, KnnPart, Method, geometry_to_dict, statics_commands
from app.mapping.recordings import Recording, phase_mask
from app.mapping.zero import ZeroRegionConfig, fit_zero_regions

logger = logging.getLogger(__name__)

# Local ICA (4.4.2, Fig. 33b): cells 3-6 carry the lateral guides -> (Fx, M); cells 1, 2 (fore-aft
# guides) and 7, 8 (pitch springs) -> (Fy, Fz). Indices are 0-based cells and signals.
LOCAL_GROUPS: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...] = (
    ((2, 3, 4, 5), (0, 3)),
    ((0, 1, 6, 7), (1, 2)),
)


@dataclass(frozen=True)
class FitConfig:
    """Options of a fit; each one is recorded in the model's training metadata."""

    seed: int = 0
    """FastICA random_state: the same seed and data give the same model."""
    zero: ZeroRegionConfig = field(default_factory=ZeroRegionConfig)
    hold_fraction: float = 0.7
    """A sample is in a trial's hold when its activity is >= this fraction of the trial's peak."""
    active_fraction: float = 0.1
    """ICA fits on samples above this fraction of their trial's peak (see module docstring)."""
    ica_samples: Literal["active", "hold", "all"] = "all"
    """Which samples of the single-direction trials FastICA sees (see module docstring)."""
    ica_scale: Literal["statics", "unit"] = "statics"
    """"statics": a typical hold maps to the statics magnitude (~N, N*m); "unit": to 1."""
    ica_max_iter: int = 1000
    ica_tol: float = 1e-4
    n_neighbors: int = 5
    """kNN: neighbours voting (scikit-learn's default)."""
    knn_label_fraction: float = 0.3
    """kNN: a trial sample is labelled with its direction above this fraction of the peak..."""
    knn_rest_fraction: float = 0.1
    """... and as REST below this one; samples in between are ambiguous and left out of training."""
    knn_max_train: int = 6000
    """kNN: at most this many training samples are kept (deterministic subsample) so models stay small."""


class FitError(ValueError):
    """The training recording cannot produce this mapping (e.g. a direction is missing)."""


def _check_training(rec: Recording, *, need_singles: bool) -> None:
    if len(rec) == 0:
        raise FitError("the training recording has no rows")
    present = set(rec.direction.tolist())
    if REST not in present and not (present & set(SINGLE_DIRECTIONS)):
        raise FitError("the training recording needs REST rows or single-direction trials")
    if need_singles:
        missing = [d for d in SINGLE_DIRECTIONS if d not in present]
        if missing:
            raise FitError(f"the training recording lacks single-direction trials: {', '.join(missing)}")
    subjects = sorted(set(rec.subject.tolist()))
    if len(subjects) > 1:
        logger.warning("training recording holds %d subjects (%s); fitting one pooled mapping",
                       len(subjects), ", ".join(subjects[:5]))


def _rest_point(rec: Recording) -> np.ndarray:
    rest_rows = rec.direction == REST
    return rec.forces[rest_rows].mean(axis=0) if rest_rows.any() else np.zeros(8)


def _ica_block(rec: Recording, rest: np.ndarray, cells: tuple[int, ...], signals: tuple[int, ...],
               cfg: FitConfig, hold: np.ndarray, active: np.ndarray, statics: np.ndarray | None
               ) -> tuple[np.ndarray, dict[str, Any]]:
    """Fit one FastICA on `cells` and return its (len(signals), 8) rows of the command matrix."""
    from sklearn.decomposition import FastICA

    x = rec.forces - rest
    singles = np.isin(rec.direction, list(SINGLE_DIRECTIONS))
    pick = {"active": active, "hold": hold, "all": np.ones_like(active)}[cfg.ica_samples]
    train = x[np.ix_(pick & singles, list(cells))]
    ica = FastICA(n_components=len(signals), random_state=cfg.seed, whiten="unit-variance",
                  max_iter=cfg.ica_max_iter, tol=cfg.ica_tol)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ica.fit(train)
    converged = not any("did not converge" in str(w.message) for w in caught)
    if not converged:
        logger.warning("FastICA did not converge in %d iterations on cells %s", cfg.ica_max_iter, cells)
    unmix = np.asarray(ica.components_, dtype=float)  # (c, len(cells))
    comp = x[:, list(cells)] @ unmix.T  # (N, c), zero at rest
    hold_singles = hold & singles
    spread = comp[hold_singles].std(axis=0) + 1e-12
    score = np.zeros((len(signals), len(signals)))
    for ci in range(len(signals)):
        for ki, k in enumerate(signals):
            plus = [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k] > 0]
            minus = [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k] < 0]
            mp = comp[hold_singles & np.isin(rec.direction, plus), ci]
            mm = comp[hold_singles & np.isin(rec.direction, minus), ci]
            if mp.size == 0 or mm.size == 0:
                raise FitError(f"no hold samples for both poles of {SIGNALS[k]}")
            score[ci, ki] = (mp.mean() - mm.mean()) / 2.0 / spread[ci]
    rows, cols = linear_sum_assignment(-np.abs(score))
    block = np.zeros((len(signals), 8))
    info: dict[str, Any] = {"cells": [c + 1 for c in cells], "converged": converged,
                            "n_iter": int(getattr(ica, "n_iter_", -1)), "score": score.tolist(),
                            "assignment": {}}
    for ci, ki in zip(rows.tolist(), cols.tolist(), strict=True):
        k = signals[ki]
        sign = 1.0 if score[ci, ki] >= 0 else -1.0
        axis_holds = hold_singles & np.isin(rec.direction, [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k]])
        comp_mag = float(np.median(np.abs(comp[axis_holds, ci]))) + 1e-12
        if statics is not None:
            target_mag = float(np.median(np.abs(statics[axis_holds, k])))
        else:
            target_mag = 1.0
        scale = sign * target_mag / comp_mag
        block[ki, list(cells)] = scale * unmix[ci]
        info["assignment"][SIGNALS[k]] = {"component": ci, "sign": sign, "scale": scale,
                                          "score": float(score[ci, ki])}
    return block, info


def _fit_ica(rec: Recording, method: Method, cfg: FitConfig, geometry: Any) -> FittedMapping:
    _check_training(rec, need_singles=True)
    rest = _rest_point(rec)
    hold = phase_mask(rec, fraction=cfg.hold_fraction)
    active = phase_mask(rec, fraction=cfg.active_fraction)
    statics = statics_commands(rec.forces, geometry) if cfg.ica_scale == "statics" else None
    groups = ((tuple(range(8)), (0, 1, 2, 3)),) if method == "ica-global" else LOCAL_GROUPS
    matrix = np.zeros((4, 8))
    blocks = []
    for cells, signals in groups:
        block, info = _ica_block(rec, rest, cells, signals, cfg, hold, active, statics)
        for k in signals:
            matrix[k] = block[signals.index(k)]
        blocks.append(info)
    model = FittedMapping(method=method, zero=_placeholder_zero(), rest=rest, matrix=matrix,
                          geometry=geometry_to_dict(geometry), training=_meta(rec, cfg, blocks=blocks))
    return _with_zero(model, rec, cfg)


def _placeholder_zero() -> Any:
    from app.mapping.zero import ZeroRegions

    return ZeroRegions.none()


def _with_zero(model: FittedMapping, rec: Recording, cfg: FitConfig) -> FittedMapping:
    model.zero = fit_zero_regions(model.apply(rec.forces), rec.direction, config=cfg.zero)
    return model


def _meta(rec: Recording, cfg: FitConfig, **extra: Any) -> dict[str, Any]:
    cfg_dict = asdict(cfg)
    return {
        "subjects": sorted(set(rec.subject.tolist())),
        "rows": len(rec),
        "directions": rec.directions(),
        "trials": sum(1 for _ in rec.trials()),
        "config": cfg_dict,
        **extra,
    }


def _fit_knn(rec: Recording, method: Method, cfg: FitConfig, geometry: Any) -> FittedMapping:
    _check_training(rec, need_singles=False)
    features: Literal["cells", "forces"] = "cells" if method == "knn-cells" else "forces"
    x = rec.forces if features == "cells" else statics_commands(rec.forces, geometry)
    labelled = phase_mask(rec, fraction=cfg.knn_label_fraction)
    active = phase_mask(rec, fraction=cfg.knn_rest_fraction)
    y = np.where(labelled, rec.direction, REST).astype(str)
    keep = labelled | ~active  # drop the ambiguous in-between samples of the ramps
    idx = np.flatnonzero(keep)
    if idx.size > cfg.knn_max_train:
        rng = np.random.default_rng(cfg.seed)
        idx = np.sort(rng.choice(idx, size=cfg.knn_max_train, replace=False))
    xs, ys = x[idx], y[idx]
    if len(set(ys.tolist())) < 2:
        raise FitError("kNN needs at least two classes in the training recording")
    scale = xs.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    part = KnnPart(features=features, x=np.asarray(xs, dtype=float), y=ys, scale=scale,
                   n_neighbors=min(cfg.n_neighbors, len(ys)))
    model = FittedMapping(method=method, zero=_placeholder_zero(), rest=_rest_point(rec), knn=part,
                          geometry=geometry_to_dict(geometry),
                          training=_meta(rec, cfg, classes=sorted(set(ys.tolist())), knn_samples=len(ys)))
    return _with_zero(model, rec, cfg)


def fit_mapping(rec: Recording, method: Method, *, config: FitConfig | None = None,
                geometry: Any = None) -> FittedMapping:
    """Fit `method` on a subject's calibration recording (tared N); see the module docstring."""
    cfg = config or FitConfig()
    if geometry is None:
        from hardware.pedal.geometry import PedalGeometry

        geometry = PedalGeometry()
    if method in ("ica-global", "ica-local"):
        return _fit_ica(rec, method, cfg, geometry)
    if method in KNN_METHODS:
        return _fit_knn(rec, method, cfg, geometry)
    if method == "statics":
        _check_training(rec, need_singles=False)
        model = FittedMapping(method="statics", zero=_placeholder_zero(), rest=_rest_point(rec),
                              geometry=geometry_to_dict(geometry), training=_meta(rec, cfg))
        return _with_zero(model, rec, cfg)
    raise FitError(f"unknown method {method!r}")


def evaluate_mapping(model: FittedMapping, rec: Recording, *,
                     include: list[str] | tuple[str, ...] | None = None) -> AccuracyTable:
    """Table 5/6 accuracy of `model` on a labelled recording (after the model's zero regions)."""
    return accuracy_table(model.command(rec.forces), rec.subject, rec.direction, rec.rep, include=include)
