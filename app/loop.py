"""The contract of the control loop: what the station, the routes and the view may ask of it.

Two loops keep it: `app.teleop.Teleop` (a thread of the station process) and
`app.control_process.TeleopProcess` (the same loop in a child process). The station holds a
`ControlLoop`, never one of them by name, so every caller is checked against this one list and both
variants are tested through it (lerobot's `robots/robot.py` is the habit: one small contract, several
devices behind it). `FrameSource` (defined beside the frames in `hardware.link`, re-exported here) is
what the loop reads of a link: the real `SerialLink` and the control process's `LinkView` both provide it.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from hardware.link import FrameSource

if TYPE_CHECKING:
    from app.control.ratelaw import ZeroRegion
    from app.teleop import Interface, MappingChoice, RunResult, RunSpec, SignalFn, TeleopConfig
    from hardware.pedal.calibration import Tare

__all__ = ["ControlLoop", "FrameSource"]


@runtime_checkable
class ControlLoop(Protocol):
    """The control loop as the rest of the station sees it (thread-safe; requests run on the next tick)."""

    config: TeleopConfig
    results: deque[RunResult]

    @property
    def peg_spec(self) -> Any: ...

    @property
    def wire_boards(self) -> dict[str, Any]: ...

    def start(self) -> ControlLoop: ...

    def stop(self) -> None: ...

    def start_run(self, spec: RunSpec, *, mapping: MappingChoice | None = None) -> dict: ...

    def stop_run(self, reason: str = ..., *, trial_id: int | None = None,
                 detach: bool = False, by: str = ...) -> RunResult | None: ...

    def estop(self, source: str = ...) -> None: ...

    def reset_estop(self, source: str = ...) -> None: ...

    def hold(self, reason: str) -> None: ...

    def reset_arm(self) -> dict: ...

    def set_interface(self, interface: Interface) -> None: ...

    def set_mapping(self, signal_fn: SignalFn | None, *, name: str, zero: ZeroRegion | None = None) -> None: ...

    def set_button_level(self, level: int) -> None: ...

    def set_tare(self, tare: Tare | None) -> None:
        """The pedal's tare in use (a loop that reads the station's tared newtons may ignore it)."""
        ...

    def reset_figures(self) -> None: ...

    def figures(self) -> dict[str, Any]: ...

    def snapshot(self) -> dict[str, Any]: ...

    def events(self) -> list[dict]: ...
