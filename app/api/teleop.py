"""Routes for teleoperation: start and stop a practice run or a trial, e-stop, reset, live state."""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket, WebSocketDisconnect
from pydantic import Field

from app.api.deps import RecordErrorRoute, StrictIn, WhoDep
from app.auth.deps import Authorized
from app.db.records import InvalidError
from app.loop import ControlLoop
from app.teleop import RunSpec
from app.viz.plan import plan_scene

router = APIRouter(prefix="/api/teleop", tags=["teleoperation"], route_class=RecordErrorRoute,
                   dependencies=[Authorized])
STATE_HZ = 30


def get_teleop(request: Request) -> ControlLoop:
    teleop = request.app.state.station.teleop
    if teleop is None:
        raise HTTPException(503, "the control loop is not running")
    return teleop


TeleopDep = Annotated[ControlLoop, Depends(get_teleop)]


class RunIn(StrictIn):
    """A practice run or a trial (SPEC §7). The study API starts recorded trials; this is the bare loop."""

    task: Literal["peg", "wire"]
    interface: Literal["pedal", "buttons"]
    kind: Literal["practice", "trial"] = "practice"
    arrangement: int = Field(0, ge=0, description="peg: index in the shared arrangement sequence")
    wire_path: str | None = Field(None, description="wire: path id, e.g. w120x90 or w120x70")
    start_plate: Literal["a", "b"] = "a"
    time_limit_s: float = Field(300.0, gt=0, le=3600)


@router.get("/state", summary="The control loop's latest snapshot and figures")
def state(teleop: TeleopDep) -> dict:
    return {"snapshot": teleop.snapshot(), "figures": teleop.figures()}


@router.get("/plan", summary="What the console's 2D plan view draws besides the snapshots: arm, workspace, boards")
def plan(teleop: TeleopDep) -> dict:
    """The static half of the plan view (docs/PAGES.md); the moving half is `/ws/state`."""
    return plan_scene(arm=teleop.config.arm, peg_spec=teleop.peg_spec, wire_boards=teleop.wire_boards)


@router.post("/run", summary="Start a practice run or an unrecorded trial")
def start_run(body: RunIn, teleop: TeleopDep) -> dict:
    try:
        return teleop.start_run(RunSpec(**body.model_dump()))
    except ValueError as exc:  # the loop's check of the run; a TeleopError is answered 409 app-wide
        raise InvalidError(str(exc)) from None


@router.post("/stop", summary="Stop the current run (its result is kept as stopped)")
def stop_run(teleop: TeleopDep, who: WhoDep) -> dict:
    """Who stopped it (the signed-in account) goes with the result: the trial's audit says so."""
    res = teleop.stop_run(f"stopped by the {who}", by=who)  # a TeleopError is answered 409 app-wide
    if res is None:
        raise HTTPException(409, "no run is in progress")
    return {"status": res.status, "result": res.result}


@router.post("/estop", summary="Emergency stop: the arm stops on the next tick")
async def estop(request: Request) -> dict:
    """On the event loop itself (not the worker pool), so slow requests cannot queue in front of it."""
    teleop = request.app.state.station.teleop
    if teleop is None:
        raise HTTPException(503, "the control loop is not running")
    teleop.estop()  # takes a lock and appends: safe here
    return {"ok": True}


@router.post("/estop/reset", summary="Release the e-stop; the arm moves again only from neutral input")
def estop_reset(teleop: TeleopDep) -> dict:
    teleop.reset_estop()
    return {"ok": True}


@router.post("/reset-arm", summary="Put the arm back at its home pose (no run in progress)")
def reset_arm(teleop: TeleopDep) -> dict:
    return teleop.reset_arm()  # a TeleopError (a run in progress) is answered 409 app-wide


class InterfaceIn(StrictIn):
    interface: Literal["pedal", "buttons"]


@router.put("/interface", summary="Which interface drives the arm outside a run")
def set_interface(body: InterfaceIn, teleop: TeleopDep) -> dict:
    teleop.set_interface(body.interface)  # a TeleopError (a run in progress) is answered 409 app-wide
    return {"interface": body.interface}


class LevelIn(StrictIn):
    level: int = Field(..., ge=0, description="index into the button box's speed levels")


@router.put("/button-level", summary="The button box's speed level, chosen before a trial")
def set_button_level(body: LevelIn, teleop: TeleopDep) -> dict:
    try:
        teleop.set_button_level(body.level)
    except ValueError as exc:  # a TeleopError is answered 409 app-wide
        raise InvalidError(str(exc)) from None
    return {"level": body.level}


@router.get("/results", summary="Results of the latest runs (newest last)")
def results(teleop: TeleopDep) -> list[dict]:
    return [{"task": r.spec.task, "interface": r.spec.interface, "kind": r.spec.kind, "status": r.status,
             "trial_id": r.trial_id, "path_length_mm": r.path_length_mm, "result": r.result}
            for r in list(teleop.results)]


@router.get("/events", summary="Recent control events: safety stops and resumes, runs")
def events(teleop: TeleopDep) -> list[dict]:
    return teleop.events()


ws_router = APIRouter(dependencies=[Authorized])


@ws_router.websocket("/ws/state")
async def state_ws(ws: WebSocket) -> None:
    """Tool pose, LEDs, wrong hits, collisions, clock and safety state at 30 Hz."""
    await ws.accept()
    station = ws.app.state.station
    loop = asyncio.get_running_loop()
    due = loop.time()
    try:
        while True:
            teleop = station.teleop
            await ws.send_json(teleop.snapshot() if teleop else {})
            # paced on deadlines, not a fixed sleep after each send: 30 a second, not 30 minus the send time
            # (the console's live plot redraws on each one); behind by more than a period, start afresh
            due = max(due + 1 / STATE_HZ, loop.time() - 1 / STATE_HZ)
            await asyncio.sleep(max(0.0, due - loop.time()))
    except (WebSocketDisconnect, RuntimeError):
        return
