"""Inputs to the arm: rate laws for the pedal, the button-box law, and the SPEC §9 safety gate. All pure.

The control tick runs ``law.command(signal4)`` (or ``ButtonLaw.command(mask)``), then
``SafetyGate.filter(now_ns, cmd, ...)``, and sends the result to the arm; the gate's events go to the
recorder. Nothing here reads a clock or does I/O.
"""

from __future__ import annotations

from app.control.buttons import ButtonLaw, ButtonLawConfig
from app.control.ratelaw import (
    ForceRateConfig,
    ForceRateLaw,
    PositionRateConfig,
    PositionRateLaw,
    PowerConfig,
    PowerLaw,
    RateLaw,
    ZeroRegion,
    make_rate_law,
)
from app.control.safety import GateResult, SafetyConfig, SafetyEvent, SafetyGate, WorkspaceBox

__all__ = [
    "ButtonLaw",
    "ButtonLawConfig",
    "ForceRateConfig",
    "ForceRateLaw",
    "GateResult",
    "PositionRateConfig",
    "PositionRateLaw",
    "PowerConfig",
    "PowerLaw",
    "RateLaw",
    "SafetyConfig",
    "SafetyEvent",
    "SafetyGate",
    "WorkspaceBox",
    "ZeroRegion",
    "make_rate_law",
]
