"""The statics mapper follows SPEC §3/§4 signs for all 8 directions through the pedal's equilibrium."""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping.directions import PATTERNS, SINGLE_DIRECTIONS
from app.mapping.fit import fit_mapping
from hardware.pedal.geometry import PedalGeometry
from hardware.pedal.statics import FootWrench, equilibrium

# A firm push per Table 4 direction: (fx N, fy N, yaw m N*m, pitch N*m). Toe up is a positive pitch
# torque (Fz = dF7 - dF8 > 0), supination a positive (anticlockwise) yaw moment.
PUSH = {"L": (-10, 0, 0, 0), "R": (10, 0, 0, 0), "F": (0, 6, 0, 0), "B": (0, -6, 0, 0),
        "TU": (0, 0, 0, 2.0), "TD": (0, 0, 0, -2.0), "S": (0, 0, 0.5, 0), "P": (0, 0, -0.5, 0)}


@pytest.mark.parametrize("direction", SINGLE_DIRECTIONS)
def test_statics_signs(direction: str, train) -> None:
    geom = PedalGeometry()
    eq = equilibrium(FootWrench(*PUSH[direction]), geom)
    tared = eq.forces8 - geom.rest_forces_n
    model = fit_mapping(train, "statics")
    cmd = model.apply(tared[None, :])[0]
    pattern = np.asarray(PATTERNS[direction])
    axis = int(np.flatnonzero(pattern)[0])
    assert np.sign(cmd[axis]) == pattern[axis]
    # The wrench is recovered: off-axis values vanish next to the pushed one.
    expected = {0: PUSH[direction][0], 1: PUSH[direction][1], 2: PUSH[direction][3] / 0.1,
                3: PUSH[direction][2]}[axis]  # Fz = pitch torque / 100 mm lever
    assert cmd[axis] == pytest.approx(expected, rel=1e-6)
    assert np.all(np.abs(np.delete(cmd, axis)) < 1e-6 * max(1.0, abs(expected)))
    assert np.array_equal(np.sign(model.command(tared[None, :])[0]), pattern)


def test_push_right_is_positive_fx_on_a_synthetic_subject(single_test) -> None:
    rec, session = single_test
    model = fit_mapping(rec, "statics")
    hold = session["phase"] == "hold"
    for d in SINGLE_DIRECTIONS:
        rows = hold & (rec.direction == d)
        k = int(np.flatnonzero(PATTERNS[d])[0])
        assert np.sign(np.median(model.apply(rec.forces[rows])[:, k])) == PATTERNS[d][k]
