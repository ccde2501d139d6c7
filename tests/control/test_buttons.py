"""Button box law: constant speed per held button, SPEC §5 bits, 3 dof (A3.1, SPEC §2)."""

from __future__ import annotations

import numpy as np
import pytest

from app.control import ButtonLaw, ButtonLawConfig
from app.control.buttons import BACKWARD, DOWN, FORWARD, LEFT, RIGHT, UP


@pytest.mark.parametrize(
    ("mask", "expected"),
    [
        (0b000001, (0, +1, 0, 0)),  # bit0 forward +y
        (0b000010, (0, -1, 0, 0)),  # bit1 backward -y
        (0b000100, (-1, 0, 0, 0)),  # bit2 left -x
        (0b001000, (+1, 0, 0, 0)),  # bit3 right +x
        (0b010000, (0, 0, +1, 0)),  # bit4 up +z
        (0b100000, (0, 0, -1, 0)),  # bit5 down -z
    ],
)
def test_each_button_one_axis_at_the_level_speed(mask: int, expected: tuple[int, ...]) -> None:
    law = ButtonLaw(ButtonLawConfig(levels_mm_s=(10.0, 25.0, 50.0)), level=1)
    assert law.command(mask) == pytest.approx(np.array(expected) * 25.0)


def test_opposites_cancel_and_axes_combine_and_no_yaw() -> None:
    law = ButtonLaw(level=2)
    assert np.array_equal(law.command(FORWARD | BACKWARD), np.zeros(4))
    assert np.array_equal(law.command(LEFT | RIGHT | UP | DOWN), np.zeros(4))
    assert law.command(FORWARD | RIGHT | UP) == pytest.approx([50.0, 50.0, 50.0, 0.0])
    assert law.command(0xFF)[3] == 0.0  # every bit set: still no wz, reserved bits ignored
    assert law.command(0b1100_0000) == pytest.approx([0, 0, 0, 0])


def test_levels_selectable_and_validated() -> None:
    law = ButtonLaw()
    speeds = []
    for level in range(3):
        law.level = level
        speeds.append(law.command(RIGHT)[0])
    assert speeds == [10.0, 25.0, 50.0]
    with pytest.raises(ValueError):
        law.level = 3
    with pytest.raises(ValueError):
        ButtonLawConfig(levels_mm_s=(10.0, -1.0))
    with pytest.raises(ValueError):
        law.command(256)
    assert law.is_neutral(0) and law.is_neutral(0b1000_0000) and not law.is_neutral(DOWN)
