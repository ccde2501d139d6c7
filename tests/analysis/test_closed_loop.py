"""The control loop on a simulated clock (app.analysis.closed_loop): the stepped clock, the in-memory
devices at their rates, and whole runs of the real loop driven by the virtual operator."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from app.analysis.closed_loop import (
    SimulatedStation,
    SteppedClock,
    VirtualButtonSource,
    VirtualPedalSource,
    scaled_operator,
)
from app.analysis.simulate import OPERATOR
from app.control.buttons import FORWARD, RIGHT
from app.control.ratelaw import ForceRateLaw
from app.demo import wrench_for_velocity
from app.teleop import RunSpec
from hardware.pedal.calibration import Calibration
from hardware.pedal.fast_statics import StaticsFastPath
from hardware.pedal.geometry import DEFAULT_GEOMETRY
from hardware.pedal.tare import TareCollector


def test_the_stepped_clock_jumps_to_each_deadline_and_holds_when_asked() -> None:
    clock = SteppedClock(t0_ns=1_000)
    clock.wait_until(5_000_000_000)  # five simulated seconds, at once
    assert clock() == 5_000_000_000
    clock.wait_until(4_000)  # a deadline already past does not turn time back
    assert clock() == 5_000_000_000
    clock.hold()
    waiter = threading.Thread(target=clock.wait_until, args=(6_000_000_000,), daemon=True)
    waiter.start()
    waiter.join(0.2)
    assert waiter.is_alive()  # held: the loop waits
    clock.release()
    waiter.join(5)
    assert not waiter.is_alive() and clock() == 6_000_000_000


def test_the_devices_send_at_their_rates_on_the_simulated_clock() -> None:
    clock = SteppedClock()
    pedal, box = VirtualPedalSource(clock, seed=3), VirtualButtonSource(clock)
    t0 = clock()
    clock.wait_until(t0 + 12_345_678)  # 12.3 ms later
    frame = pedal.latest
    assert frame is not None and frame.msg.seq == 12 and frame.t_ns == t0 + 12_000_000  # 1 kHz
    assert pedal.latest is frame  # the same frame until the next millisecond
    box.mask = RIGHT | FORWARD
    held = box.latest
    assert held is not None and held.msg.seq == 2 and held.t_ns == t0 + 10_000_000  # 200 Hz: every 5 ms
    clock.wait_until(t0 + 15_000_000)
    assert box.latest.msg.mask == RIGHT | FORWARD and box.latest.msg.seq == 3


@pytest.mark.parametrize("v", [(20.0, 0.0, 0.0, 0.0), (0.0, -15.0, 10.0, 0.0), (12.0, 12.0, -8.0, 0.0)])
def test_the_operators_foot_comes_back_through_cells_tare_and_statics_as_its_velocity(v) -> None:
    """wrench_for_velocity -> the virtual pedal's cells and ADC -> the real tare -> statics -> rate law:
    the loop's command is the velocity the operator wanted, up to the ADC noise (1.5 counts, 0.05 N a
    count: a few hundredths of a newton, a tenth of a mm/s at the law's 5 mm/s per N)."""
    clock = SteppedClock()
    pedal = VirtualPedalSource(clock, seed=5)
    tares = TareCollector(Calibration.default(), DEFAULT_GEOMETRY)
    for counts in pedal.rest_frames(tares.samples):
        tares.add(counts)
    assert tares.tare is not None
    statics, law = StaticsFastPath(DEFAULT_GEOMETRY), ForceRateLaw()
    pedal.wrench = wrench_for_velocity(np.array(v))
    commands = []
    for _ in range(50):
        clock.wait_until(clock() + 1_000_000)
        cmd, _neutral = law.command_one(statics(tares.tared(pedal.latest.msg.adc)).tolist())
        commands.append(cmd)
    assert np.mean(commands, axis=0)[:3] == pytest.approx(v[:3], abs=1.0)


def test_a_run_on_the_loop_takes_half_the_time_at_twice_the_speed_and_repeats_exactly() -> None:
    """The truth of the simulated study rests on this: the scaled operator runs the same path k times
    faster. Wire with the buttons (the cheapest run): completed and scored by the loop, time x speed
    constant within the 3.5 % docs/ANALYSIS.md measured, and the same seed gives the same run."""
    spec = RunSpec(task="wire", interface="buttons", time_limit_s=None)
    times = {}
    with SimulatedStation(seed=9) as station:
        for speed in (1.0, 2.0):
            result, started = station.run(spec, scaled_operator(OPERATOR, speed))
            assert result.status == "completed" and result.result["success"], result.result
            assert started["tool"] == "ring" and started["start_plate"] == "a"
            times[speed] = result.result["completion_time_s"]
    assert times[2.0] * 2 == pytest.approx(times[1.0], rel=0.035)
    with SimulatedStation(seed=9) as again:
        first, _ = again.run(spec, scaled_operator(OPERATOR, 1.0))
    assert first.result["completion_time_s"] == times[1.0]
