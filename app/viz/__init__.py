"""The viser 3D view of the station (issue 4, item 7): :class:`SceneView` fed with :class:`VizSnapshot`."""

from __future__ import annotations

from app.viz.scene import (
    PedalViz,
    PegBoardViz,
    PegViz,
    SceneSetup,
    SceneView,
    VizSnapshot,
    WireViz,
    board_viz,
    default_geometry,
    load_urdf,
    wire_viz,
)

__all__ = [
    "PedalViz",
    "PegBoardViz",
    "PegViz",
    "SceneSetup",
    "SceneView",
    "VizSnapshot",
    "WireViz",
    "board_viz",
    "default_geometry",
    "load_urdf",
    "wire_viz",
]
