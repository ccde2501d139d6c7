"""Routes for the station's devices: health, the live pedal, the virtual foot and button box."""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket, WebSocketDisconnect
from pydantic import Field, StrictBool

from app.api.deps import RecordErrorRoute, StrictIn
from app.auth.deps import Authorized
from app.station import Station
from hardware.virtual.launcher import VirtualDeviceError, VirtualProcess

log = logging.getLogger(__name__)
router = APIRouter(prefix="", route_class=RecordErrorRoute, dependencies=[Authorized])
LIVE_HZ = 30


def get_station(request: Request) -> Station:
    return request.app.state.station


StationDep = Annotated[Station, Depends(get_station)]


@router.get("/api/health", tags=["station"], summary="Link state and counters of every device")
def health(station: StationDep) -> dict:
    """`link` is the pedal link: connected, port, device (INFO fields), frames, lost, crc_errors,
    decode_errors, rate_hz (measured over the last second)."""
    return station.health()


@router.get("/api/pedal/latest", tags=["pedal"], summary="Latest pedal sample, converted")
def pedal_latest(station: StationDep) -> dict:
    """Counts, newtons, tared newtons, statics Fx Fy Fz M, pose from forward kinematics, mode."""
    reading = station.pedal_reading()
    if reading is None:
        raise HTTPException(503, "no pedal sample yet: is the pedal connected? see /api/health")
    out = reading.as_dict()
    out["fresh"] = station.pedal.is_fresh() if station.pedal else False
    return out


@router.post("/api/pedal/tare", tags=["pedal"], summary="Tare the pedal from the next rest samples")
def pedal_tare(station: StationDep) -> dict:
    """Take the foot off the pedal first: the next samples become the zero of the tared newtons."""
    if station.pedal is None or not station.pedal.connected:
        raise HTTPException(409, "the pedal is not connected")
    try:
        station.request_tare()
    except RuntimeError as exc:
        raise HTTPException(409, str(exc)) from None
    return {"ok": True, "samples": 200}


class FootWrenchIn(StrictIn):
    """The virtual foot's wrench on the pedal (SPEC §3 axes): N, N, N·m, N·m."""

    fx: float = Field(0.0, ge=-200, le=200, description="N, + to the subject's right")
    fy: float = Field(0.0, ge=-200, le=200, description="N, + forward")
    m: float = Field(0.0, ge=-20, le=20, description="N·m about z, + supination (anticlockwise from above)")
    pitch: float = Field(0.0, ge=-20, le=20, description="N·m about the pitch axis, + toe up")


class ButtonsIn(StrictIn):
    mask: int = Field(..., ge=0, le=63, description="bit0 forward, 1 backward, 2 left, 3 right, 4 up, 5 down")


def _virtual(station: Station, kind: str) -> VirtualProcess:
    vp = station.virtual.get(kind)
    if vp is None:
        raise HTTPException(409, f"the {kind} is not virtual (STATION_{kind.upper()}_PORT is not 'virtual')")
    return vp


def _command(station: Station, kind: str, **cmd: object) -> dict:
    try:
        return _virtual(station, kind).command(**cmd)
    except ValueError as exc:  # the device refused the command
        raise HTTPException(422, f"virtual {kind}: {exc}") from None
    except VirtualDeviceError as exc:
        raise HTTPException(503, str(exc)) from None


@router.put("/api/virtual/foot", tags=["virtual devices"], summary="Push the virtual foot now")
def virtual_foot(body: FootWrenchIn, station: StationDep) -> dict:
    return _command(station, "pedal", wrench=[body.fx, body.fy, body.m, body.pitch])


@router.put("/api/virtual/buttons", tags=["virtual devices"], summary="Hold virtual buttons now")
def virtual_buttons(body: ButtonsIn, station: StationDep) -> dict:
    return _command(station, "buttons", mask=body.mask)


class BoardIn(StrictIn):
    """What the virtual task board's hardware does now: pegs held, one peg tapped, the ring on the wire."""

    pegs: int | None = Field(None, ge=0, le=31, description="bit i: peg i + 1's button held")
    tap: int | None = Field(None, ge=1, le=5, description="peg 1..5 pressed and released (two frames)")
    wire: StrictBool | None = Field(None, description="the ring touches the wire (true) or not; a JSON boolean")


@router.put("/api/virtual/board", tags=["virtual devices"], summary="Press pegs or touch the wire of the virtual board")
def virtual_board(body: BoardIn, station: StationDep) -> dict:
    cmd = body.model_dump(exclude_none=True)
    if not cmd:
        raise HTTPException(422, "give pegs, tap or wire")
    if "board" not in station.virtual and "arm" in station.virtual:
        raise HTTPException(409, "the task board is the virtual controller's (STATION_ARM=virtual): its "
                            "simulation presses the buttons and touches the wire as the arm moves; for a board "
                            "pressed from here, start the station with STATION_BOARD_PORT=virtual")
    return _command(station, "board", **cmd)


@router.post("/api/virtual/{kind}/{action}", tags=["virtual devices"],
             summary="Unplug or replug a virtual device")
def virtual_plug(kind: str, action: str, station: StationDep) -> dict:
    if kind not in ("pedal", "buttons", "board"):
        raise HTTPException(404, f"no virtual device {kind!r}; use pedal, buttons or board")
    if action not in ("unplug", "replug"):
        raise HTTPException(404, f"unknown action {action!r}; use unplug or replug")
    return _command(station, kind, action=action)


@router.websocket("/ws/live")
async def live(ws: WebSocket) -> None:
    """Pushes the latest pedal reading and link state at 30 Hz."""
    await ws.accept()
    station: Station = ws.app.state.station
    try:
        while True:
            reading = station.pedal_reading()
            link = station.pedal.status().as_dict() if station.pedal else None
            await ws.send_json({"pedal": reading.as_dict() if reading else None, "link": link})
            await asyncio.sleep(1 / LIVE_HZ)
    except (WebSocketDisconnect, RuntimeError):
        return
