"""Settings for a station that needs no device and no arm: its routes, its records, its pages.

Why: a station at rest with its virtual pedal, button box and controller takes more than half a core of
this 2-core machine (docs/STATION.md) for as long as a module keeps it, beside whatever the other worker
runs. With no device and the arm over EGM awaiting a controller that never comes, the loop waits on the
arm's socket and the whole station costs a few % of a core. A module whose tests run no trial on the loop
(sign-in, rights, reports) opts in.
"""

from __future__ import annotations


def without_devices() -> dict[str, object]:
    """Settings keywords: no pedal, button box or board, the arm over EGM with no controller (on a port
    of its own each time the station starts: STATION_ARM_PORT=0)."""
    return {"pedal_port": "none", "buttons_port": "none", "board_port": "none", "arm": "egm", "arm_port": 0}
