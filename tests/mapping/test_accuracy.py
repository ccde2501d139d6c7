"""Tables 5 and 6 criterion on hand-worked vectors (P_c and P_t counted by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.mapping.accuracy import accuracy_table, count_trial
from app.mapping.directions import PATTERNS


def test_table4_signs_and_table6_unions() -> None:
    assert PATTERNS["L"] == (-1, 0, 0, 0) and PATTERNS["R"] == (1, 0, 0, 0)
    assert PATTERNS["F"] == (0, 1, 0, 0) and PATTERNS["B"] == (0, -1, 0, 0)
    assert PATTERNS["TU"] == (0, 0, 1, 0) and PATTERNS["TD"] == (0, 0, -1, 0)
    assert PATTERNS["S"] == (0, 0, 0, 1) and PATTERNS["P"] == (0, 0, 0, -1)
    assert PATTERNS["LF"] == (-1, 1, 0, 0) and PATTERNS["RB"] == (1, -1, 0, 0)
    assert PATTERNS["LTD"] == (-1, 0, -1, 0) and PATTERNS["BTU"] == (0, -1, 1, 0)


def test_single_direction_left_by_hand() -> None:
    v = np.array([
        [-1.0, 0, 0, 0],    # correct: Fx<0, rest 0
        [-2.0, 0, 0, 0.5],  # wrong: M != 0
        [0.0, 0, 0, 0],     # zero vector: not counted at all
        [1.0, 0, 0, 0],     # wrong sign
        [-0.5, 0, 0, 0],    # correct
    ])
    assert count_trial(v, "L") == (2, 4)


def test_single_direction_pronation_by_hand() -> None:
    v = np.array([[0, 0, 0, -0.3], [0.1, 0, 0, -0.3], [0, 0, 0, 0.2]])
    assert count_trial(v, "P") == (1, 3)


def test_diagonal_by_hand() -> None:
    lf = np.array([
        [-1.0, 1.0, 0, 0],  # correct
        [-1.0, 0.0, 0, 0],  # wrong: Fy must be > 0 too
        [-1.0, 2.0, 0, 0],  # correct
        [0.0, 0.0, 0, 0],   # zero: excluded
        [1.0, 1.0, 0, 0],   # wrong sign of Fx
        [-1.0, 1.0, 0.1, 0],  # wrong: Fz != 0
    ])
    assert count_trial(lf, "LF") == (2, 5)
    btd = np.array([[0, -1.0, -1.0, 0], [0, -1.0, 1.0, 0], [0, 0, -1.0, 0]])
    assert count_trial(btd, "BTD") == (1, 3)


def test_undefined_when_everything_is_zero() -> None:
    table = accuracy_table(np.zeros((3, 4)), ["A"] * 3, ["R"] * 3, [1] * 3)
    assert table.counts[("A", "R")] == (0, 0)
    assert math.isnan(table.accuracy("A", "R"))
    assert math.isnan(table.direction_mean("R"))  # neither 0 nor 100


def test_reps_pooled_subject_mean_and_sample_std() -> None:
    # Subject A, direction F: rep 1 has 1 of 2 correct, rep 2 has 3 of 3 -> pooled 4/5 = 0.8.
    # Subject B, direction F: 2 of 5 -> 0.4. Mean 0.6, sample sd sqrt(2 * 0.2^2 / 1) = 0.2828.
    f_ok, f_bad = [0, 1.0, 0, 0], [1.0, 1.0, 0, 0]
    rows = ([("A", "F", 1, f_ok), ("A", "F", 1, f_bad)] + [("A", "F", 2, f_ok)] * 3
            + [("B", "F", 1, f_ok)] * 2 + [("B", "F", 1, f_bad)] * 3
            + [("A", "REST", 1, [5.0, 5.0, 5.0, 5.0])])  # REST is not a direction of the tables
    subj, dirs, reps, vecs = zip(*rows, strict=True)
    table = accuracy_table(np.array(vecs), subj, dirs, reps)
    assert table.directions == ["F"]
    assert table.trial_counts[("A", "F", 1)] == (1, 2)
    assert table.trial_counts[("A", "F", 2)] == (3, 3)
    assert table.accuracy("A", "F") == pytest.approx(0.8)
    assert table.accuracy("B", "F") == pytest.approx(0.4)
    assert table.direction_mean("F") == pytest.approx(0.6)
    assert table.direction_std("F") == pytest.approx(math.sqrt(0.08))


def test_total_is_mean_over_directions_and_skips_undefined() -> None:
    rows = [("A", "L", 1, [-1.0, 0, 0, 0]), ("A", "L", 1, [1.0, 0, 0, 0]),  # L: 1/2
            ("A", "R", 1, [1.0, 0, 0, 0]),                                   # R: 1/1
            ("A", "S", 1, [0.0, 0, 0, 0])]                                   # S: undefined
    subj, dirs, reps, vecs = zip(*rows, strict=True)
    table = accuracy_table(np.array(vecs), subj, dirs, reps)
    assert table.total() == pytest.approx(0.75)
    assert table.to_dict()["directions"]["S"]["mean"] is None


def test_report_sd_matches_spread_over_direction_means() -> None:
    # 4.4.1: global ICA per direction F, B, TU, TD, L, R, S, P = 98, 97, 96, 98, 91.64, 91.45, 88.03,
    # 88.05 -> the report's "93% +- 4%": mean 93.5, sample sd over directions 4.2.
    v = np.array([98, 97, 96, 98, 91.64, 91.45, 88.03, 88.05])
    assert round(float(v.mean())) == 93 or round(float(v.mean())) == 94
    assert round(float(np.std(v, ddof=1))) == 4
