"""The control tick's statics (and a fitted statics model's one-sample path) against the exact model over
the workspace, in the elastic and the isometric mode, cold and warm-started.

The tolerance is the mechanics' own: a load cell reads in steps of one 10-bit ADC count, 0.06 N
(`hardware/calibration/pedal_v1.json`: 0.059-0.063 N per count); the fast path must stay within a tenth
of that (6 mN on Fx, Fy, Fz) and within that force on the pedal's lever for M (6 mN x 0.1 m = 0.6 mN*m),
so no reading the pedal can make comes out differently. Foot wrenches span the report's pushes past the
elastic range (18 N, 18 N, 1.6 N*m, 3 N*m: `docs/VIRTUAL_DEVICES.md`), with a count of cell noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping.model import FittedMapping
from app.mapping.zero import ZeroRegions
from app.teleop import Teleop
from hardware.pedal.fast_statics import StaticsFastPath
from hardware.pedal.geometry import DEFAULT_GEOMETRY as G
from hardware.pedal.statics import EquilibriumError, FootWrench, command_from_tared, equilibrium

COUNT_N = 0.06  # one ADC count of a cell
TOL = np.array([COUNT_N / 10, COUNT_N / 10, COUNT_N / 10, COUNT_N / 10 * 0.1])  # Fx, Fy, Fz N; M N*m
LIMITS = (18.0, 18.0, 1.6, 3.0)  # fx, fy, M, pitch: past the elastic range on every axis


def _workspace_readings(n: int, seed: int) -> dict[str, list[np.ndarray]]:
    """Tared cell readings of the pedal at rest under random foot wrenches, one count of noise, by mode."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[np.ndarray]] = {"elastic": [], "isometric": []}
    while min(len(v) for v in out.values()) < n:
        scale = rng.choice([0.25, 1.0])  # a quarter of the range keeps half the pushes elastic
        w = FootWrench(*(rng.uniform(-1, 1, 4) * np.array(LIMITS) * scale))
        try:
            eq = equilibrium(w)
        except EquilibriumError:
            continue
        if len(out[eq.mode]) < n:
            out[eq.mode].append(eq.forces8 - G.rest_forces_n + rng.normal(0, COUNT_N, 8))
    return out


READINGS = _workspace_readings(60, seed=12)


@pytest.mark.parametrize("mode", ["elastic", "isometric"])
def test_the_fast_path_is_the_exact_model_cold_and_warm(mode: str) -> None:
    cold, warm = StaticsFastPath(), StaticsFastPath()
    for t in READINGS[mode]:
        exact = command_from_tared(t)
        cold._last = None  # each from the linearised inverse at home
        assert np.all(np.abs(cold(t) - exact) <= TOL), (t, cold(t), exact)
        assert np.all(np.abs(warm(t) - exact) <= TOL), (t, warm(t), exact)  # from the previous reading's pose
    assert cold.fallbacks == warm.fallbacks == 0


def test_a_slow_push_sampled_at_1khz_stays_exact() -> None:
    """The tick's case: consecutive readings a millisecond apart, each warm-started from the last."""
    fast = StaticsFastPath()
    for fx in np.linspace(0.0, 12.0, 40):
        t = equilibrium(FootWrench(fx_n=fx, fy_n=fx / 3, m_nm=fx / 20)).forces8 - G.rest_forces_n
        assert np.all(np.abs(fast(t) - command_from_tared(t)) <= TOL)


def test_the_loops_statics_is_the_exact_model() -> None:
    loop = Teleop(pedal=None, buttons=None, tared=lambda adc: np.zeros(8))
    for t in READINGS["elastic"] + READINGS["isometric"]:
        assert np.all(np.abs(loop._statics(t) - command_from_tared(t)) <= TOL)


def test_a_fitted_statics_model_on_the_tick_is_its_exact_model() -> None:
    model = FittedMapping(method="statics", zero=ZeroRegions(lo=(0.0,) * 4, hi=(0.0,) * 4))
    batch = np.array(READINGS["elastic"] + READINGS["isometric"])
    exact = model.apply(batch)
    for t, want in zip(batch, exact, strict=True):
        assert np.all(np.abs(model.apply_one(t) - want) <= TOL)


def test_a_degenerate_reading_falls_back_to_the_exact_model() -> None:
    fast = StaticsFastPath()
    t = np.full(8, -G.preload_n - 5.0)  # every guide slack: no pose from lengths
    np.testing.assert_allclose(fast(t), command_from_tared(t), atol=1e-9)
