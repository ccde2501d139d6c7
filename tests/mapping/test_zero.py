"""Zero regions: bands from the subject's own noise, applied inclusively; rest noise is silenced."""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping.directions import SINGLE_DIRECTIONS
from app.mapping.fit import fit_mapping
from app.mapping.zero import ZeroRegionConfig, ZeroRegions, fit_zero_regions


def _labelled() -> tuple[np.ndarray, np.ndarray]:
    # Fx noise: REST values -0.2..0.3 and Fx during an F trial (which does not involve Fx) up to 0.5.
    cmds = np.array([
        [-0.2, 0.1, 0.0, 0.01], [0.3, -0.1, 0.0, -0.02],      # REST
        [0.5, 4.0, 0.0, 0.0], [-0.1, 5.0, 0.2, 0.0],           # F: Fx, Fz, M are noise; Fy is signal
        [-6.0, 0.4, 0.0, 0.0],                                 # L: Fy, Fz, M are noise; Fx is signal
    ])
    dirs = np.array(["REST", "REST", "F", "F", "L"])
    return cmds, dirs


def test_minmax_over_noise_by_hand() -> None:
    cmds, dirs = _labelled()
    z = fit_zero_regions(cmds, dirs)
    assert z.lo[0] == pytest.approx(-0.2) and z.hi[0] == pytest.approx(0.5)   # L's -6 is signal, not noise
    assert z.lo[1] == pytest.approx(-0.1) and z.hi[1] == pytest.approx(0.4)   # F's 4, 5 are signal
    assert z.lo[2] == 0.0 and z.hi[2] == pytest.approx(0.2)                   # band always holds 0


def test_rest_only_and_margin() -> None:
    cmds, dirs = _labelled()
    z = fit_zero_regions(cmds, dirs, config=ZeroRegionConfig(source="rest", margin=2.0))
    assert z.lo[0] == pytest.approx(-0.4) and z.hi[0] == pytest.approx(0.6)
    assert z.config.source == "rest" and z.config.margin == 2.0


def test_percentile_trims_outliers() -> None:
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 1, size=(10_001, 4))
    noise[0, 0] = 100.0  # one spike
    dirs = np.full(len(noise), "REST")
    wide = fit_zero_regions(noise, dirs)
    trimmed = fit_zero_regions(noise, dirs, config=ZeroRegionConfig(measure="percentile", percentile=99.0))
    assert wide.hi[0] == 100.0
    assert 2.0 < trimmed.hi[0] < 3.0  # the 99th percentile of a unit normal is 2.33


def test_apply_is_inclusive_and_asymmetric() -> None:
    z = ZeroRegions((-1.0, -0.5, -0.1, -0.2), (2.0, 0.5, 0.1, 0.2))
    out = z.apply(np.array([[-1.0, 0.6, 0.05, -0.3], [2.0001, -0.5, -0.2, 0.2]]))
    np.testing.assert_array_equal(out, [[0.0, 0.6, 0.0, -0.3], [2.0001, 0.0, -0.2, 0.0]])


def test_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match="margin"):
        ZeroRegionConfig(margin=0.0)
    with pytest.raises(ValueError, match="source"):
        ZeroRegionConfig(source="everything")  # type: ignore[arg-type]


@pytest.mark.parametrize("method", ["statics", "global_ica"])
def test_fitted_zero_regions_silence_fresh_rest(method: str, train, subject) -> None:
    model = fit_mapping(train, method)
    fresh, _ = subject.record(SINGLE_DIRECTIONS[:1], reps=1, session_seed=9)
    rest = fresh.only(["REST"])
    moving = np.any(model.command(rest.forces) != 0.0, axis=1)
    assert moving.mean() <= 0.02  # a resting foot commands (almost) nothing
    assert model.zero.config == ZeroRegionConfig()  # the choice travels with the model
