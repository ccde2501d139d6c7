"""Rate laws: zero regions, gains, saturation, alternatives (SPEC §3 axes, §6 control)."""

from __future__ import annotations

import numpy as np
import pytest

from app.control import (
    ForceRateConfig,
    ForceRateLaw,
    PositionRateLaw,
    PowerConfig,
    PowerLaw,
    RateLaw,
    ZeroRegion,
    make_rate_law,
)


def test_every_law_satisfies_the_protocol() -> None:
    for law in (ForceRateLaw(), PositionRateLaw(), PowerLaw()):
        assert isinstance(law, RateLaw)
        assert np.array_equal(law.command(np.zeros(4)), np.zeros(4))
        assert law.is_neutral(np.zeros(4)) is True


def test_zero_region_inside_is_zero_outside_shifts_from_the_edge() -> None:
    zero = ZeroRegion(low=(-1.0, -0.5, -0.5, -0.02), high=(0.4, 0.5, 0.5, 0.02))  # asymmetric x band
    law = ForceRateLaw(ForceRateConfig(gain=(5.0, 5.0, 5.0, 1.0), zero=zero))
    assert np.array_equal(law.command([0.39, -0.49, 0.5, 0.02]), np.zeros(4))
    # 2.4 N right: 2.0 N beyond the band edge at 0.4 N -> 10 mm/s; -3 N: 2 N beyond -1 -> -10 mm/s.
    assert law.command([2.4, 0.0, 0.0, 0.0]) == pytest.approx([10.0, 0, 0, 0])
    assert law.command([-3.0, 0.0, 0.0, 0.0]) == pytest.approx([-10.0, 0, 0, 0])
    # Table 4 signs map straight through: forward (+Fy) -> +vy, toe up (+Fz) -> +vz, supination (+M) -> +wz.
    v = law.command([0.0, 1.5, -1.5, 0.12])
    assert v == pytest.approx([0.0, 5.0, -5.0, 0.1])
    cut = ForceRateLaw(ForceRateConfig(gain=(5.0, 5.0, 5.0, 1.0), zero=zero, deadband="cut"))
    assert cut.command([2.4, 0, 0, 0]) == pytest.approx([12.0, 0, 0, 0])  # raw signal: a step at the edge
    assert not law.is_neutral([0.41, 0, 0, 0])


def test_saturation_per_axis() -> None:
    law = ForceRateLaw(ForceRateConfig(max_speed=(50.0, 20.0, 30.0, 0.5)))
    v = law.command([100.0, -100.0, 100.0, -10.0])
    assert v == pytest.approx([50.0, -20.0, 30.0, -0.5])


def test_batch_shape_and_bad_input() -> None:
    law = ForceRateLaw()
    s = np.zeros((7, 3, 4))
    s[..., 0] = 2.5
    v = law.command(s)
    assert v.shape == (7, 3, 4) and np.allclose(v[..., 0], 5.0 * (2.5 - 0.5))
    assert law.is_neutral(np.zeros((5, 4))).shape == (5,)
    with pytest.raises(ValueError):
        law.command([1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        ZeroRegion(low=(0.1, -1, -1, -1), high=(1, 1, 1, 1))  # a band that excludes 0
    with pytest.raises(ValueError):
        ForceRateConfig(max_speed=(0.0, 1, 1, 1))


def test_with_zero_swaps_in_the_subjects_bands() -> None:
    law = ForceRateLaw().with_zero(ZeroRegion.symmetric((2.0, 2.0, 2.0, 0.1)))
    assert np.array_equal(law.command([1.9, 0, 0, 0]), np.zeros(4))
    assert law.command([3.0, 0, 0, 0])[0] == pytest.approx(5.0)


def test_zero_region_from_the_fitted_mapping_bands() -> None:
    from app.mapping.zero import ZeroRegions

    fitted = ZeroRegions(lo=(-1.2, -0.8, -0.3, -0.05), hi=(0.9, 0.7, 0.4, 0.03))
    law = ForceRateLaw().with_zero(ZeroRegion.from_bands(fitted))
    # The mapping zeroes inside its bands; the law's shift starts the speed from 0 at the same edges.
    s = np.array([[0.9, 0.0, 0.0, 0.0], [1.9, -1.8, 0.4, -0.15]])
    assert law.command(fitted.apply(s)) == pytest.approx(np.array([[0, 0, 0, 0], [5.0, -5.0, 0.0, -0.1]]))
    with pytest.raises(ValueError):
        ZeroRegion.from_bands(object())


def test_position_rate_full_speed_at_the_end_of_travel() -> None:
    law = PositionRateLaw()
    # SPEC §4: x travel ±20 mm; pitch ±10°; yaw ±12.45°. Default gains reach saturation there...
    travel = np.array([20.0, -20.0, np.radians(10.0), np.radians(12.45)])
    assert law.command(travel) == pytest.approx([50.0, -50.0, 50.0, 0.5])
    # ... and not at half travel (proportional there: well under the limit, over a third of it).
    half = np.abs(law.command(travel / 2)) / [50.0, 50.0, 50.0, 0.5]
    assert np.all((half > 0.4) & (half < 0.6))
    assert np.array_equal(law.command([0.3, -0.3, 0.005, -0.005]), np.zeros(4))


def test_power_law_is_gentle_near_neutral_and_reaches_full_scale() -> None:
    law = PowerLaw(PowerConfig(full_scale=(10.0, 10.0, 10.0, 0.5), exponent=2.0,
                               zero=ZeroRegion.symmetric((0.0, 0.0, 0.0, 0.0))))
    v = law.command([5.0, -10.0, 20.0, 0.25])
    # half of full scale, squared: a quarter of max; at or past full scale: max.
    assert v == pytest.approx([12.5, -50.0, 50.0, 0.125])
    linear = PowerLaw(PowerConfig(exponent=1.0, zero=ZeroRegion.symmetric((0.0,) * 4)))
    force = ForceRateLaw(ForceRateConfig(gain=(5.0, 5.0, 5.0, 1.0), zero=ZeroRegion.symmetric((0.0,) * 4)))
    s = np.random.default_rng(0).uniform(-12, 12, size=(50, 4)) * [1, 1, 1, 0.05]
    assert np.allclose(linear.command(s), force.command(s))


def test_make_rate_law_by_name() -> None:
    assert isinstance(make_rate_law("force_rate"), ForceRateLaw)
    law = make_rate_law("power", exponent=3.0, zero=ZeroRegion.symmetric((1.0,) * 4))
    assert isinstance(law, PowerLaw) and law.config.exponent == 3.0
    with pytest.raises(ValueError):
        make_rate_law("telepathy")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        make_rate_law("force_rate", gains=(1, 1, 1, 1))


@pytest.mark.parametrize("deadband", ["shift", "cut"])
def test_the_per_tick_scalar_path_gives_the_vectorised_numbers(deadband):
    from app.control.ratelaw import ForceRateConfig, PositionRateConfig, PositionRateLaw

    rng = np.random.default_rng(3)
    zero = ZeroRegion(low=(-0.4, -0.6, -0.5, -0.03), high=(0.7, 0.5, 0.2, 0.01))
    for law in (ForceRateLaw(ForceRateConfig(zero=zero, deadband=deadband)),
                PositionRateLaw(PositionRateConfig(zero=zero, deadband=deadband))):
        for s in rng.normal(scale=[8, 8, 8, 0.4], size=(2000, 4)):
            vel, neutral = law.command_one(s.tolist())
            assert np.allclose(vel, law.command(s), rtol=0, atol=1e-12)
            assert neutral == law.is_neutral(s)
