"""The control process's hand-over pipe (`app.control_process.Outbox`): records never drop, snapshots
are the newest, and a snapshot still goes out when every flush has records in front of it."""

from __future__ import annotations

import os

from app.control_process import Outbox, read_messages


def test_a_snapshot_is_sent_even_when_records_come_before_every_flush() -> None:
    r, w = os.pipe()
    out = Outbox(w)
    for tick in range(20):  # the loop clocked by the arm: frames are waiting at every flush
        out.put(("frames", tick))
        out.put_snapshot(("snap", tick))
        out.flush()
    out.close()
    got: list = []
    read_messages(r, got.append)
    os.close(r)
    assert [m for m in got if m[0] == "frames"] == [("frames", t) for t in range(20)]
    snaps = [m[1] for m in got if m[0] == "snap"]
    assert snaps == list(range(20)), "each flush that drained the records sent the newest snapshot"
