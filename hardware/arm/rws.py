"""Program control of the IRC5 over Robot Web Services (RWS 1.0, RobotWare 6): what a lab does from the
FlexPendant, from the station PC instead.

`ArmProgram` reads the controller's state (motors, operating mode, RAPID execution, whether
FootStationEGM is asked to keep running) and does the four things a session needs: motors on, start
the EGM module from its main, end it cleanly, stop RAPID. Every call goes through abb-robot-client's
`RWS` (its HTTP requests, digest sign-in and replies), not hand-made URLs; this module only names the
RAPID symbol of hardware/arm/rapid/FootStationEGM.mod and turns the library's failures into one error
with a message a researcher can act on.

Rules of the controller that stay the controller's: motors go on from RWS only in automatic mode (in
manual mode the enabling device does it), RAPID starts only with motors on, and an RWS client needs the
controller's "Remote Start" policy where the lab has one. Nothing here can override the FlexPendant or an
e-stop. `python -m app arm` is the command line (docs/ARM.md "Robot Web Services").
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any

from abb_robot_client.rws import RWS

log = logging.getLogger(__name__)

TASK = "T_ROB1"  # the IRB120's motion task, where FootStationEGM.mod is loaded
KEEP_RUNNING = "FootStationEGM/fs_keep_running"  # PERS bool: FALSE ends the module after its session
DEFAULT_URL = "http://192.168.125.1"  # the IRC5's service port (X2)


class RwsError(RuntimeError):
    """The controller refused or could not be reached; the message says which and what to check."""


@dataclass(frozen=True, slots=True)
class ProgramState:
    controller: str  # init, motoroff, motoron, guardstop, emergencystop, emergencystopreset, sysfail
    operation_mode: str  # AUTO, MANR (manual reduced speed), MANF, ...
    rapid: str  # running or stopped
    keep_running: bool | None  # FootStationEGM's fs_keep_running (None: the module is not loaded)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


class ArmProgram:
    """The IRC5's program, driven over RWS. One per controller; not thread-safe (one caller at a time)."""

    def __init__(self, url: str = DEFAULT_URL, *, username: str | None = None, password: str | None = None,
                 client: Any = None) -> None:
        self.url = url.rstrip("/")
        self._rws = client if client is not None else RWS(self.url, username, password)

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # requests' connection errors, the library's ABBException and HTTP errors
            raise RwsError(f"{what} on {self.url}: {exc}") from exc

    def state(self) -> ProgramState:
        ctrl = self._call("reading the controller state", self._rws.get_controller_state)
        mode = self._call("reading the operating mode", self._rws.get_operation_mode)
        rapid = self._call("reading the RAPID execution state", self._rws.get_execution_state).ctrlexecstate
        try:
            keep: bool | None = self._rws.get_rapid_variable(KEEP_RUNNING, TASK).strip().upper() == "TRUE"
        except Exception:  # the module is not loaded (or the symbol is not readable): say so, not fail
            keep = None
        return ProgramState(controller=str(ctrl), operation_mode=str(mode), rapid=str(rapid), keep_running=keep)

    def motors_on(self) -> ProgramState:
        st = self.state()
        if st.controller == "motoron":
            return st
        if st.operation_mode != "AUTO":
            raise RwsError(f"motors on over RWS needs automatic mode; the controller is in {st.operation_mode}: "
                           "hold the enabling device on the FlexPendant instead")
        self._call("switching the motors on", self._rws.set_controller_state, "motoron")
        return self.state()

    def start(self) -> ProgramState:
        """FootStationEGM from its main: the arm goes to its start pose, then waits for the station's EGM."""
        st = self.state()
        if st.controller != "motoron":
            raise RwsError(f"RAPID starts only with the motors on; the controller is {st.controller}")
        if st.keep_running is None:
            raise RwsError("FootStationEGM is not loaded in T_ROB1 (hardware/arm/rapid/, docs/ARM.md)")
        if st.rapid == "running":
            return st
        self._call("moving the program pointer to main", self._rws.resetpp)
        self._call("starting RAPID", self._rws.start, "asis", [TASK])
        return self.state()

    def end(self) -> ProgramState:
        """Ask FootStationEGM to end after its session (fs_keep_running := FALSE): it resets EGM and stops
        by itself once the station stops answering (docs/ARM.md)."""
        self._call("setting fs_keep_running", self._rws.set_rapid_variable, KEEP_RUNNING, "FALSE", TASK)
        return self.state()

    def stop(self) -> ProgramState:
        """Stop RAPID now (the controller holds the arm where it is)."""
        self._call("stopping RAPID", self._rws.stop)
        return self.state()
