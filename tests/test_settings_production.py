"""STATION_ENVIRONMENT=production refuses every simulated part: a study's data must come from the bench."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from app.settings import Settings

REAL = {"pedal_port": "/dev/ttyACM0", "buttons_port": "/dev/ttyACM1", "board_port": "/dev/ttyACM2",
        "arm": "egm", "environment": "production", "_env_file": None}


def test_a_bench_of_real_devices_is_accepted() -> None:
    assert Settings(**REAL).arm == "egm"


@pytest.mark.parametrize(("field", "value", "names"), [
    ("arm", "virtual", "STATION_ARM=virtual"), ("arm", "sim", "STATION_ARM=sim"),
    ("board_port", "virtual", "STATION_BOARD_PORT"), ("pedal_port", "sim", "STATION_PEDAL_PORT")])
def test_production_refuses_a_simulated_part_and_names_the_setting(field: str, value: str, names: str) -> None:
    with pytest.raises(ValidationError, match=names):
        Settings(**{**REAL, field: value})
