"""Fitted models: JSON round trip gives identical outputs; one-sample path equals the batch path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.mapping.fit import FitError, fit_mapping
from app.mapping.model import METHODS, FittedMapping, ModelError


@pytest.mark.parametrize("method", METHODS)
def test_save_load_round_trip(method: str, train, single_test, tmp_path) -> None:
    rec, _ = single_test
    model = fit_mapping(train, method)
    path = tmp_path / "model.json"
    model.save(path)
    loaded = FittedMapping.load(path)
    assert loaded.method == method and loaded.zero == model.zero
    np.testing.assert_array_equal(loaded.apply(rec.forces), model.apply(rec.forces))
    np.testing.assert_array_equal(loaded.command(rec.forces), model.command(rec.forces))
    # the one-sample path: the same affine map (linear methods); statics' scalar form of the model, held
    # against it over the workspace within a tenth of an ADC count (tests/hardware/test_fast_statics.py)
    tol = 6e-3 if method == "statics" else 1e-12
    for i in (0, len(rec) // 2):
        np.testing.assert_allclose(loaded.apply_one(rec.forces[i]), model.apply(rec.forces[i:i + 1])[0],
                                   rtol=0 if method == "statics" else 1e-12, atol=tol)


def test_the_methods_are_spelled_as_the_study_definition_spells_them() -> None:
    """One name for one thing: the fit methods are the study definition's (experiments/a3.json: global_ica)."""
    from typing import get_args

    from app.study.definition import FitMethod

    assert set(METHODS) == set(get_args(FitMethod))


def test_a_model_file_written_with_the_old_hyphenated_name_loads_under_the_one_name(train, tmp_path) -> None:
    model = fit_mapping(train, "global_ica")
    data = model.to_dict()
    data["method"] = "ica-global"  # how `python -m app.mapping fit` wrote it before
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    loaded = FittedMapping.load(path)
    assert loaded.method == "global_ica"
    np.testing.assert_array_equal(loaded.matrix, model.matrix)
    data["method"] = "ica_global"  # neither spelling: refused
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match="unknown method"):
        FittedMapping.load(path)


def test_linear_model_is_small(train, tmp_path) -> None:
    model = fit_mapping(train, "global_ica")
    path = tmp_path / "m.json"
    model.save(path)
    data = json.loads(path.read_text())
    assert data["version"] == 1 and len(data["matrix"]) == 4 and len(data["matrix"][0]) == 8
    assert data["zero_regions"]["config"]["measure"] == "minmax"
    assert path.stat().st_size < 50_000


def test_bad_model_files(tmp_path) -> None:
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(ModelError, match="not JSON"):
        FittedMapping.load(p)
    p.write_text(json.dumps({"format": "foot-station/mapping", "version": 99}))
    with pytest.raises(ModelError, match="version 99"):
        FittedMapping.load(p)


def test_ica_needs_all_single_directions(train) -> None:
    with pytest.raises(FitError, match="lacks single-direction trials: S, P"):
        fit_mapping(train.only(["REST", "L", "R", "F", "B", "TU", "TD"]), "global_ica")
