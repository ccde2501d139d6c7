"""Fitting every Chapter 4 method on one subject's labelled calibration recording.

Training data are the subject's 8 single-direction trials (and REST, which the zero regions need):
the report fits its ICA models on them and tests on fresh single and diagonal trials (Fig. 30).

ICA choices, which the report leaves open:
- FastICA is fitted on every sample of the 8 single-direction trials (the REST trial is left out; it
  only feeds the zero regions and the rest point). Each trial's idle start and end keep the sources
  sparse (mostly 0, now and then large), the super-Gaussian shape FastICA's contrast looks for.
  Fitting on the active samples only (`ica_samples="active"`) was measured far worse on synthetic
  subjects: global ICA often converged to mixed components (off-axis/on-axis RMS ~1.0 against ~0.1).
- The command is W @ (F - F_rest): zero at home, not at the ICA data mean, because a rate law must
  see 0 when the foot rests.
- Each component is assigned to one of the signals by an optimal assignment (Hungarian,
  scipy.optimize.linear_sum_assignment) on the score s[c, k] = (mean of component c over the holds of
  the + pole of signal k - mean over the holds of its - pole) / 2, normalised by the component's spread
  over all holds. The sign is that of the score; the scale makes the median |component| over those
  holds equal to the median |statics signal| over the same holds, so the ICA output is approximately
  in N / N*m.
- FastICA is restarted `ica_restarts` times from seeds derived from `seed` and the run whose
  components are most specific (|assigned score| over the norm of the component's scores, averaged)
  is kept: a single run sometimes stops on a saddle that mixes two sources at 45 degrees.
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
from app.mapping.zero import ZeroRegionConfig, ZeroRegions, fit_zero_regions
from hardware.pedal.geometry import PedalGeometry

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
    ica_restarts: int = 4
    """FastICA runs (random_state = seed + 7919 r); the one whose components are most specific to one
    signal each on the labelled holds is kept (quality in the training metadata)."""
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


_SCALE_SAMPLES = 4000  # hold rows through the (slow, exact) statics model to set the ICA scale
_RESTART_STRIDE = 7919  # a prime: restart seeds of neighbouring --seed values do not coincide


def _run_fastica(train: np.ndarray, n: int, random_state: int, cfg: FitConfig) -> tuple[np.ndarray, bool, int]:
    from sklearn.decomposition import FastICA

    ica = FastICA(n_components=n, random_state=random_state, whiten="unit-variance",
                  max_iter=cfg.ica_max_iter, tol=cfg.ica_tol)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ica.fit(train)
    converged = not any("did not converge" in str(w.message) for w in caught)
    return np.asarray(ica.components_, dtype=float), converged, int(getattr(ica, "n_iter_", -1))


def _score(comp: np.ndarray, directions: np.ndarray, hold_singles: np.ndarray,
           signals: tuple[int, ...]) -> np.ndarray:
    """s[c, k]: half the difference of component c between the holds of k's + and - poles, in spreads."""
    spread = comp[hold_singles].std(axis=0) + 1e-12
    score = np.zeros((comp.shape[1], len(signals)))
    for ki, k in enumerate(signals):
        plus = [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k] > 0]
        minus = [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k] < 0]
        mp = comp[hold_singles & np.isin(directions, plus)]
        mm = comp[hold_singles & np.isin(directions, minus)]
        if mp.shape[0] == 0 or mm.shape[0] == 0:
            raise FitError(f"no hold samples for both poles of {SIGNALS[k]}")
        score[:, ki] = (mp.mean(axis=0) - mm.mean(axis=0)) / 2.0 / spread
    return score


def _ica_block(rec: Recording, rest: np.ndarray, cells: tuple[int, ...], signals: tuple[int, ...],
               cfg: FitConfig, hold: np.ndarray, active: np.ndarray, statics: np.ndarray | None
               ) -> tuple[np.ndarray, dict[str, Any]]:
    """Fit one FastICA on `cells` and return its (len(signals), 8) rows of the command matrix."""
    x = rec.forces - rest
    singles = np.isin(rec.direction, list(SINGLE_DIRECTIONS))
    pick = {"active": active, "hold": hold, "all": np.ones_like(active)}[cfg.ica_samples]
    train = x[np.ix_(pick & singles, list(cells))]
    hold_singles = hold & singles
    attempts: list[dict[str, Any]] = []
    for attempt in range(max(1, cfg.ica_restarts)):
        # Deterministic restarts: FastICA can stop on a saddle (two sparse sources mixed at 45 degrees,
        # "converged" after one iteration); the labelled holds say which run separated them.
        random_state = cfg.seed + _RESTART_STRIDE * attempt
        unmix, converged, n_iter = _run_fastica(train, len(signals), random_state, cfg)
        comp = x[:, list(cells)] @ unmix.T  # (N, c), zero at rest
        score = _score(comp, rec.direction, hold_singles, signals)
        rows, cols = linear_sum_assignment(-np.abs(score))
        quality = float(np.mean(np.abs(score[rows, cols]) / (np.linalg.norm(score[rows], axis=1) + 1e-12)))
        attempts.append({"random_state": random_state, "converged": converged, "n_iter": n_iter,
                         "quality": quality, "unmix": unmix, "comp": comp, "score": score})
    best = max(attempts, key=lambda a: (a["quality"], -attempts.index(a)))
    unmix, comp, score = best["unmix"], best["comp"], best["score"]
    converged, n_iter = best["converged"], best["n_iter"]
    if not converged:
        logger.warning("FastICA did not converge in %d iterations on cells %s", cfg.ica_max_iter, cells)
    rows, cols = linear_sum_assignment(-np.abs(score))
    block = np.zeros((len(signals), 8))
    info: dict[str, Any] = {"cells": [c + 1 for c in cells], "converged": converged, "n_iter": n_iter,
                            "random_state": best["random_state"], "score": score.tolist(),
                            "quality": best["quality"],
                            "restarts": [{k: a[k] for k in ("random_state", "quality", "n_iter")}
                                         for a in attempts],
                            "assignment": {}}
    for ci, ki in zip(rows.tolist(), cols.tolist(), strict=True):
        k = signals[ki]
        sign = 1.0 if score[ci, ki] >= 0 else -1.0
        axis_holds = hold_singles & np.isin(rec.direction, [d for d in SINGLE_DIRECTIONS if PATTERNS[d][k]])
        if statics is not None:
            axis_holds &= ~np.isnan(statics[:, k])
            target_mag = float(np.median(np.abs(statics[axis_holds, k])))
        else:
            target_mag = 1.0
        comp_mag = float(np.median(np.abs(comp[axis_holds, ci]))) + 1e-12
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
    statics = None
    if cfg.ica_scale == "statics":
        # Only the holds set the scale; forward kinematics on every row would dominate a long fit.
        # At most _SCALE_SAMPLES evenly spread hold rows: the scale is a median, robust to thinning.
        rows = np.flatnonzero(hold)
        if rows.size > _SCALE_SAMPLES:
            rows = rows[np.linspace(0, rows.size - 1, _SCALE_SAMPLES).astype(int)]
        statics = np.full((len(rec), 4), np.nan)
        statics[rows] = statics_commands(rec.forces[rows], geometry)
    groups = ((tuple(range(8)), (0, 1, 2, 3)),) if method == "global_ica" else LOCAL_GROUPS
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


def _placeholder_zero() -> ZeroRegions:
    return ZeroRegions.none()  # replaced by `_with_zero` once the model can compute its outputs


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
    features: Literal["cells", "forces"] = "cells" if method == "knn_cells" else "forces"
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
    model = FittedMapping(method=method, zero=_placeholder_zero(), knn=part,
                          geometry=geometry_to_dict(geometry),
                          training=_meta(rec, cfg, classes=sorted(set(ys.tolist())), knn_samples=len(ys)))
    return _with_zero(model, rec, cfg)


def fit_mapping(rec: Recording, method: Method, *, config: FitConfig | None = None,
                geometry: Any = None) -> FittedMapping:
    """Fit `method` on a subject's calibration recording (tared N); see the module docstring."""
    cfg = config or FitConfig()
    if geometry is None:
        geometry = PedalGeometry()
    if method in ("global_ica", "local_ica"):
        return _fit_ica(rec, method, cfg, geometry)
    if method in KNN_METHODS:
        return _fit_knn(rec, method, cfg, geometry)
    if method == "statics":
        _check_training(rec, need_singles=False)
        model = FittedMapping(method="statics", zero=_placeholder_zero(),
                              geometry=geometry_to_dict(geometry), training=_meta(rec, cfg))
        return _with_zero(model, rec, cfg)
    raise FitError(f"unknown method {method!r}")


def evaluate_mapping(model: FittedMapping, rec: Recording, *,
                     include: list[str] | tuple[str, ...] | None = None) -> AccuracyTable:
    """Table 5/6 accuracy of `model` on a labelled recording (after the model's zero regions)."""
    return accuracy_table(model.command(rec.forces), rec.subject, rec.direction, rec.rep, include=include)
