"""Routes of the trial replay (app/replay.py): open a recorded trial, play, pause, speed, seek.

Why routes and not viser's own panel: the replay page (``/replay/{trial_id}``) and any lab script drive
the same few calls, each answered with the replay's state (the shown sample's recorded tool pose and
joints included), so a test or a script can check what the view shows.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel, Field

from app.api.deps import RecordErrorRoute, StrictIn
from app.auth.deps import Authorized
from app.db import records
from app.db.records import ConflictError
from app.replay import MAX_SPEED, MIN_SPEED, ReplayPlayer

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/replay", tags=["replay"], route_class=RecordErrorRoute, dependencies=[Authorized])


def get_player(request: Request) -> ReplayPlayer:
    """The app's one player, made on first use (its view process starts with the first replay)."""
    state = request.app.state
    player = getattr(state, "replay", None)
    if player is None:
        settings, station = state.settings, state.station
        teleop = station.teleop

        def loop_running() -> bool:
            return bool(teleop is not None and (teleop.snapshot() or {}).get("run"))

        kwargs: dict[str, Any] = {} if teleop is None else {"base_yaw_rad": teleop.config.arm.base_yaw_rad}
        # bound where the live view is (loopback by default): pages reach it through /replay-view/, signed in
        player = ReplayPlayer(state.sessionmaker, host=settings.viser_host, port=settings.replay_port,
                              running=loop_running, **kwargs)
        state.replay = player
    return player


PlayerDep = Annotated[ReplayPlayer, Depends(get_player)]


class ReplaySample(BaseModel):
    index: int
    t_ns: int
    t_s: float
    """From the trial's first sample."""
    tool_mm: list[float]
    tool_yaw_rad: float
    joints_rad: list[float]


class ReplayOut(BaseModel):
    trial_id: int
    task: str
    interface: str
    url: str
    """The replay's own 3D view (a separate viser server; the live view is not touched)."""
    view_ready: bool
    """Its view process answers: pages load the relayed view (`/replay-view/`) only then (it takes a few
    seconds to start on the first replay; a page loaded before would show the relay's 502)."""
    n_samples: int
    duration_s: float
    t_s: float
    playing: bool
    speed: float
    paused_reason: str | None
    sample: ReplaySample
    """The recorded sample the view shows now."""


class OpenIn(StrictIn):
    trial_id: int = Field(ge=1)
    at_s: float = Field(0.0, ge=0)


class SpeedIn(StrictIn):
    speed: float = Field(description=f"{MIN_SPEED} (¼×) to {MAX_SPEED} (8×)")


class SeekIn(StrictIn):
    t_s: float = Field(description="Seconds from the trial's first sample")


@router.post("", response_model=ReplayOut, summary="Open a recorded trial in the replay view")
def open_replay(body: OpenIn, player: PlayerDep, request: Request) -> dict:
    """Refused (409) while a trial is running; 404 for an unknown trial, 422 for one with no samples."""
    with request.app.state.sessionmaker() as db:
        running = records.running_trial(db)
    if running is not None:
        raise ConflictError(f"trial {running.id} is running: replay after it has ended")
    return player.open(body.trial_id, at_s=body.at_s)


@router.get("", response_model=ReplayOut, summary="The replay's state and the sample it shows")
def replay_state(player: PlayerDep) -> dict:
    return player.state()


@router.post("/play", response_model=ReplayOut, summary="Play from the current time")
def replay_play(player: PlayerDep) -> dict:
    return player.play()


@router.post("/pause", response_model=ReplayOut, summary="Pause")
def replay_pause(player: PlayerDep) -> dict:
    return player.pause()


@router.put("/speed", response_model=ReplayOut, summary="Playback speed, ¼× to 8×")
def replay_speed(body: SpeedIn, player: PlayerDep) -> dict:
    return player.set_speed(body.speed)


@router.post("/seek", response_model=ReplayOut, summary="Show the trial at a time (the slider)")
def replay_seek(body: SeekIn, player: PlayerDep) -> dict:
    return player.seek(body.t_s)
