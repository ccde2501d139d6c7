"""Fixtures for device tests: real virtual-device processes behind real ptys."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from hardware.virtual.launcher import VirtualProcess


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.002) -> float:
    """Poll `pred` until true; returns the seconds it took, fails the test on timeout."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(step)
    return time.monotonic() - t0


@pytest.fixture
def buttons_device(tmp_path_factory) -> Iterator[VirtualProcess]:
    vp = VirtualProcess("buttons", rate_hz=500).start()
    try:
        yield vp
    finally:
        vp.stop()


@pytest.fixture
def pedal_device() -> Iterator[VirtualProcess]:
    vp = VirtualProcess("pedal", rate_hz=1000).start()
    try:
        yield vp
    finally:
        vp.stop()
