"""The one tare collector (station, control process, demo): rest batches accepted, a foot refused."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hardware.pedal import DEFAULT_GEOMETRY, Calibration
from hardware.pedal.tare import REST_TARE_SAMPLES, TARE_MAX_OFFSET_N, TareCollector


def rest_counts(cal: Calibration, rng: np.random.Generator, n: int, *, extra_n: float = 0.0) -> np.ndarray:
    """n samples at rest: the design preloads (plus `extra_n` on cell 1) with 1.5 counts of noise."""
    f = DEFAULT_GEOMETRY.rest_forces_n.copy()
    f[0] += extra_n
    exact = cal.offset_counts + f / cal.newtons_per_count
    return np.rint(exact + rng.normal(0, 1.5, (n, 8))).astype(int)


def feed(tc: TareCollector, batch: np.ndarray) -> list:
    return [t for t in (tc.add(tuple(row)) for row in batch) if t is not None]


def test_rest_batch_is_the_tare_and_reads_zero() -> None:
    cal = Calibration.default()
    tc = TareCollector(cal, DEFAULT_GEOMETRY)
    batch = rest_counts(cal, np.random.default_rng(1), REST_TARE_SAMPLES)
    before = tc.tared(batch[0])
    assert np.all(np.abs(before) < 0.5)  # preloads subtracted before any tare: near zero at rest
    taken = feed(tc, batch)
    assert len(taken) == 1 and tc.source == "auto" and tc.tare is taken[0]
    np.testing.assert_allclose(tc.tared(batch).mean(axis=0), 0.0, atol=1e-9)  # the batch's own mean
    assert feed(tc, batch) == []  # once taken, samples are not collected again until asked


def test_a_foot_resting_on_the_pedal_is_refused() -> None:
    cal = Calibration.default()
    tc = TareCollector(cal, DEFAULT_GEOMETRY)
    heavy = rest_counts(cal, np.random.default_rng(2), REST_TARE_SAMPLES, extra_n=2 * TARE_MAX_OFFSET_N)
    assert feed(tc, heavy) == [] and tc.rejected == 1 and tc.tare is None
    assert len(feed(tc, rest_counts(cal, np.random.default_rng(3), REST_TARE_SAMPLES))) == 1


def test_request_takes_a_new_one_and_use_sets_a_given_one() -> None:
    cal = Calibration.default()
    tc = TareCollector(cal, DEFAULT_GEOMETRY)
    first = feed(tc, rest_counts(cal, np.random.default_rng(4), REST_TARE_SAMPLES))[0]
    tc.request()
    assert tc.source == "pending" and tc.collecting
    second = feed(tc, rest_counts(cal, np.random.default_rng(5), REST_TARE_SAMPLES))[0]
    assert tc.source == "requested" and second is not first
    other = TareCollector(cal, DEFAULT_GEOMETRY)
    other.use(first)
    assert other.source == "given" and not other.collecting
    x = rest_counts(cal, np.random.default_rng(6), 3)
    np.testing.assert_array_equal(other.tared(x), first.tared(x.astype(float)))


def test_wait_returns_the_tare_taken_on_another_thread() -> None:
    cal = Calibration.default()
    tc = TareCollector(cal, DEFAULT_GEOMETRY)
    with pytest.raises(TimeoutError, match="foot off the pedal"):
        tc.wait(0.01)
    batch = rest_counts(cal, np.random.default_rng(7), REST_TARE_SAMPLES)
    t = threading.Thread(target=feed, args=(tc, batch))
    t.start()
    assert tc.wait(10.0) is tc.tare
    t.join()


@pytest.mark.parametrize("wrench", [(6.0, 0, 0, 0), (0, 2.5, 0, 0), (0, 0, 0.4, 0)])
def test_a_steady_push_that_moves_no_cell_far_is_refused(wrench: tuple[float, ...]) -> None:
    """A horizontal push loads opposed cells in pairs: fx = 6 N moves no cell by even 2 N (under the
    per-cell bound), yet a tare taken under it would read that push as neutral for the rest of the day."""
    from hardware.pedal.foot import DEFAULT_FOOT
    from hardware.pedal.statics import FootWrench, equilibrium

    cal = Calibration.default()
    pushed = np.asarray(equilibrium(FootWrench(*wrench), DEFAULT_GEOMETRY, foot=DEFAULT_FOOT).forces8, float)
    assert np.abs(pushed - DEFAULT_GEOMETRY.rest_forces_n).max() < TARE_MAX_OFFSET_N  # the blind spot
    exact = cal.offset_counts + pushed / cal.newtons_per_count
    batch = np.rint(exact + np.random.default_rng(8).normal(0, 1.5, (REST_TARE_SAMPLES, 8))).astype(int)
    tc = TareCollector(cal, DEFAULT_GEOMETRY)
    assert feed(tc, batch) == [] and tc.rejected == 1 and tc.tare is None
