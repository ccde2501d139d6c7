"""The link's rate is frames per second of the device's clock (`t_us`), not of their arrival."""

from __future__ import annotations

import time

import pytest

from hardware import protocol
from hardware.link import TimedMessage
from hardware.polled import LinkMirror


def _mirror() -> LinkMirror:
    link = LinkMirror("mirror://pedal", kind=1)
    link.set_state({"connected": True, "device": {"protocol": 1, "kind": 1, "rate_hz": 1000, "channels": 8,
                                                  "firmware": "test"}})
    return link


def _feed(link: LinkMirror, t_us: list[int], arrived_ns: int) -> None:
    link.feed(TimedMessage(protocol.Sample(i, t % 2**32, (0,) * 8), arrived_ns) for i, t in enumerate(t_us))


def test_frames_forwarded_late_in_one_batch_still_show_the_devices_rate():
    link = _mirror()
    # 1.5 s of a 1 kHz device, all arriving at once now (a host or a forwarding process late to read)
    _feed(link, [k * 1000 for k in range(1500)], time.monotonic_ns())
    assert link.rate_hz() == pytest.approx(1000.0, rel=1e-9)
    assert link.status().rate_hz == 1000.0


def test_lost_frames_lower_the_rate_and_a_wrap_of_the_device_clock_does_not_break_it():
    link = _mirror()
    start = 2**32 - 400_000  # micros() wraps 0.4 s into the window
    _feed(link, [start + k * 2000 for k in range(1000)], time.monotonic_ns())  # every other 1 kHz frame lost
    assert link.rate_hz() == pytest.approx(500.0, rel=1e-9)


def test_a_young_link_rates_over_its_age_and_a_silent_or_closed_one_shows_zero():
    link = _mirror()
    _feed(link, [k * 1000 for k in range(200)], time.monotonic_ns())  # 0.2 s old: over its 199 intervals
    assert link.rate_hz() == pytest.approx(1000.0, rel=1e-9)
    link = _mirror()
    _feed(link, [k * 1000 for k in range(30)], time.monotonic_ns())  # under 50 ms: too young to say
    assert link.rate_hz() == 0.0
    link = _mirror()
    _feed(link, [k * 1000 for k in range(1500)], time.monotonic_ns() - 1_100_000_000)  # nothing for 1.1 s
    assert link.rate_hz() == 0.0
    link = _mirror()
    _feed(link, [k * 1000 for k in range(1500)], time.monotonic_ns())
    link.set_state({"connected": False})
    assert link.rate_hz() == 0.0
