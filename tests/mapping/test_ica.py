"""ICA mappings: determinism, assignment, and removal of the cross-talk a coupled foot shows in statics."""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping.accuracy import COUPLED_LEAKS, crosstalk_ratio
from app.mapping.directions import PATTERNS, SINGLE_DIRECTIONS
from app.mapping.fit import FitConfig, fit_mapping


@pytest.fixture(scope="module")
def coupled_data(coupled_subject):
    train, _ = coupled_subject.record(SINGLE_DIRECTIONS, reps=2, session_seed=1)
    test, session = coupled_subject.record(SINGLE_DIRECTIONS, reps=1, session_seed=2)
    return train, test, session["phase"] == "hold"


def test_ica_removes_most_of_the_coupled_crosstalk(coupled_data) -> None:
    train, test, hold = coupled_data
    statics = fit_mapping(train, "statics").apply(test.forces)
    s_pairs = crosstalk_ratio(statics, test.direction, hold, leaks=COUPLED_LEAKS)
    s_all = crosstalk_ratio(statics, test.direction, hold)
    assert s_pairs > 0.2  # the subject's foot really leaks lateral <-> torsion and forward -> pitch
    for method in ("global_ica", "local_ica"):
        cmd = fit_mapping(train, method, config=FitConfig(seed=3)).apply(test.forces)
        assert crosstalk_ratio(cmd, test.direction, hold, leaks=COUPLED_LEAKS) < s_pairs / 3
        # Over all off-axis signals ICA is lower too, but not by as much: what remains is the pedal's
        # own non-linearity (elastic vs isometric cells), which no linear map undoes.
        assert crosstalk_ratio(cmd, test.direction, hold) < s_all


@pytest.mark.parametrize("method", ["global_ica", "local_ica"])
def test_each_direction_drives_its_own_signal(method: str, train, single_test) -> None:
    rec, session = single_test
    model = fit_mapping(train, method)
    cmd = model.apply(rec.forces)
    hold = session["phase"] == "hold"
    pats = np.array([PATTERNS[d] for d in rec.direction])
    # Unit-free: each signal relative to its typical value in the holds that drive it.
    scale = np.array([np.median(np.abs(cmd[hold & (pats[:, k] != 0), k])) for k in range(4)])
    for d in SINGLE_DIRECTIONS:
        med = np.median(cmd[hold & (rec.direction == d)], axis=0) / scale
        k = int(np.flatnonzero(PATTERNS[d])[0])
        assert np.sign(med[k]) == PATTERNS[d][k]
        assert abs(med[k]) == np.abs(med).max()


def test_local_ica_uses_only_its_cells(train) -> None:
    m = fit_mapping(train, "local_ica").matrix
    assert m is not None
    # Fx and M from cells 3-6; Fy and Fz from cells 1, 2, 7, 8 (4.4.2).
    assert np.all(m[[0, 3]][:, [0, 1, 6, 7]] == 0.0)
    assert np.all(m[[1, 2]][:, [2, 3, 4, 5]] == 0.0)


def test_deterministic_for_a_seed(train) -> None:
    a = fit_mapping(train, "global_ica", config=FitConfig(seed=5))
    b = fit_mapping(train, "global_ica", config=FitConfig(seed=5))
    np.testing.assert_array_equal(a.matrix, b.matrix)
    assert a.zero == b.zero


def test_rest_maps_to_zero(train) -> None:
    model = fit_mapping(train, "global_ica")
    np.testing.assert_allclose(model.apply(model.rest), np.zeros(4), atol=1e-12)
