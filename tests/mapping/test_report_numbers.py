"""Every per-direction figure the report comparison prints beside ours is the report's own (4.3, 4.4, A2).

The sentences are quoted from the report; each number is read out of the quote here, so a typo in
`REPORT_NUMBERS` (or a figure the report does not give) fails.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from app.mapping.report import REPORT_NUMBERS

QUOTES = {
    # 4.3, statics
    ("statics", "single", ("F", "B", "TU", "TD")):
        "the directions of F, B, TU and TD, which have the average detection accuracy of 96%, 96%, 97% and 99%",
    ("statics", "single", ("L", "R", "S", "P")):
        "for the directions of L, R, S and P, the average detection accuracies fall to 70%, 62%, 50% and 65%",
    ("statics", "single", ("total",)): "Using the static modeling as mapping method yields 80%",
    ("statics", "diagonal", ("total",)): "80% and 52% of correct selections results for single and diagonal",
    ("statics", "diagonal", ("LTU", "LTD")): "in directions of LTU and LTD, with accuracy of 18% and 24%",
    # 4.4.1, global ICA
    ("global_ica", "single", ("total", "sd")): "the average and standard deviation of 93%±4%",
    ("global_ica", "single", ("F", "B", "TU", "TD")):
        "The accuracy of {F, B, TU, TD} maintain in high level with 98%, 97%, 96% and 98%",
    ("global_ica", "single", ("L", "R", "S", "P")):
        "The direction of {L, R, S, P} also have a good prediction accuracy with 91.64%, 91.45%, 88.03% and 88.05%",
    ("global_ica", "diagonal", ("total",)): "The total average accuracy on twelve diagonal directions is 65%",
    ("global_ica", "diagonal", ("LTU",)): "especially in LTU direction which is 46%",
    ("global_ica", "diagonal", ("LF",)): "the combined direction of LF has an accuracy rate of 86%",
    # 4.4.2, local ICA
    ("local_ica", "single", ("total",)): "And the total average accuracy reaches 95%",
    ("local_ica", "single", ("TD",)): "with toe down direction achieving 100% accuracy",
    ("local_ica", "single", ("L",)): "Even the lowest direction, left direction, has prediction accuracy of 90%",
    ("local_ica", "diagonal", ("total",)): "The total average accuracy on twelve diagonal directions is 63%",
    ("local_ica", "diagonal", ("LTU",)): "46% in global ICA and 44% in local ICA",
    # A2, Table A4 (kNN case 1: F1..F8; case 2: Fx, Fy, Fz, M), rows L, R, F, B, TU, TD, S, P
    ("knn_cells", "single", ("total",)): "The total average prediction rate for case 1 is 64%",
    ("knn_forces", "single", ("total",)): "similar as that in case 2 which has accuracy of 60%",
    ("knn_cells", "single", ("L", "R", "F", "B", "TU", "TD", "S", "P")):
        "| L | 64 | | R | 63 | | F | 61 | | B | 68 | | TU | 67 | | TD | 65 | | S | 58 | | P | 66 |",
    ("knn_forces", "single", ("L", "R", "F", "B", "TU", "TD", "S", "P")):
        "| L | 55 | | R | 60 | | F | 59 | | B | 67 | | TU | 64 | | TD | 56 | | S | 49 | | P | 68 |",
}


def _numbers(quote: str, n: int) -> list[float]:
    values = [float(v) / 100 for v in re.findall(r"(\d+(?:\.\d+)?)(?=%| \|)", quote)]
    return values[-n:] if len(values) > n else values


@pytest.mark.parametrize("key", list(QUOTES), ids=lambda k: f"{k[0]}-{k[1]}-{'-'.join(k[2])}")
def test_each_figure_is_the_reports_sentence(key) -> None:
    method, kind, names = key
    got = _numbers(QUOTES[key], len(names))
    assert len(got) == len(names), (QUOTES[key], got)
    ref = REPORT_NUMBERS[(method, kind)]
    for name, value in zip(names, got, strict=True):
        # the report's precision: whole per cent, or two decimals where it prints them
        assert ref[name] == pytest.approx(value, abs=0.005), (method, kind, name)


def test_no_figure_is_shown_that_the_report_does_not_give() -> None:
    quoted = {(m, k, n) for (m, k, names) in QUOTES for n in names}
    derived = {("knn_cells", "single", "sd"), ("knn_forces", "single", "sd")}
    shown = {(m, k, n) for (m, k), ref in REPORT_NUMBERS.items() for n in ref}
    assert shown - quoted == derived


@pytest.mark.parametrize("method", ["knn_cells", "knn_forces"])
def test_knn_spread_is_that_of_table_a4s_eight_values(method: str) -> None:
    ref = REPORT_NUMBERS[(method, "single")]
    values = [ref[d] for d in ("L", "R", "F", "B", "TU", "TD", "S", "P")]
    assert ref["sd"] == pytest.approx(float(np.std(values, ddof=1)), abs=0.005)
    assert ref["total"] == pytest.approx(float(np.mean(values)), abs=0.005)
