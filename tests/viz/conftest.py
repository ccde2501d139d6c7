"""A real viser server (SceneView on a free port) and a real websocket client that decodes its frames.

The client speaks viser's wire format: a ``viser-v<version>`` subprotocol; each binary frame is
[u64 msgpack size][u64 zstd size][zstd(msgpack {"messages": [...]})][binary buffers]. Messages are dicts
with a ``type`` (the message class name) and, for scene nodes, a ``name``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
import websockets.sync.client
import zstandard

from app.viz import SceneSetup, SceneView, default_geometry


def _fill(obj: Any, buffers: list[np.ndarray]) -> Any:
    """Replace viser's binary placeholders ({"__binary_index": i, "dtype": ...}) by the arrays."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return buffers[obj["__binary_index"]].view(np.dtype(obj["dtype"]))
        return {k: _fill(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_fill(v, buffers) for v in obj]
    return obj


def decode_frame(raw: bytes) -> list[dict[str, Any]]:
    size = int.from_bytes(raw[0:8], "little")
    csize = int.from_bytes(raw[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(raw[16:16 + csize], max_output_size=size))
    buffers, offset = [], 16 + csize
    for n in inner["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8  # each buffer is 8-byte aligned
        buffers.append(np.frombuffer(raw, dtype=np.uint8, count=n, offset=offset))
        offset += n
    return list(_fill(inner["messages"], buffers))


@dataclass
class Recorder:
    """Frames received by a live websocket client: (arrival perf_counter s, decoded messages)."""

    frames: list[tuple[float, list[dict[str, Any]]]] = field(default_factory=list)
    replay_done: threading.Event = field(default_factory=threading.Event)
    stop: threading.Event = field(default_factory=threading.Event)
    error: list[BaseException] = field(default_factory=list)

    def messages(self) -> list[dict[str, Any]]:
        return [m for _, msgs in self.frames for m in msgs]


STALL_S = 0.2  # a gap this long (six 30 Hz periods) is the host stalling, not the view's rate


def robot_update_times(frames: list[tuple[float, list[dict[str, Any]]]], link: str = "/robot/") -> list[float]:
    """Arrival times of the frames that move a robot link (names starting with `link`)."""
    return [ts for ts, msgs in frames
            if any(m["type"] == "SetOrientationMessage" and m["name"].startswith(link) for m in msgs)]


def robot_update_rate_hz(frames: list[tuple[float, list[dict[str, Any]]]], link: str = "/robot/") -> float:
    """Updates per second of the frames that move a robot link (names starting with `link`) while the host
    ran: the mean gap between them without the gaps of a stall (a loaded host has stopped every process
    for a second). Not the median: viser flushes in windows, so the gaps alternate between two values."""
    times = robot_update_times(frames, link)
    gaps = np.diff(times)
    running = gaps[gaps < STALL_S]
    assert len(running) >= 10, f"{len(times)} robot updates, {len(gaps) - len(running)} stalls"
    return len(running) / float(running.sum())


def _run_client(url: str, rec: Recorder) -> None:
    try:
        with websockets.sync.client.connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                                            max_size=None, compression=None) as ws:
            while not rec.stop.is_set():
                try:
                    raw = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                msgs = decode_frame(raw)
                rec.frames.append((time.perf_counter(), msgs))
                if any(m.get("type") == "ReplayDoneMessage" for m in msgs):
                    rec.replay_done.set()
    except BaseException as exc:  # surfaced by the fixture
        rec.error.append(exc)


@pytest.fixture
def view() -> Iterator[SceneView]:
    board, wire = default_geometry(arrangement=0, wire="w120x90")
    v = SceneView(SceneSetup(tool="ring", board=board, wire=wire), port=0)
    v.start()
    try:
        yield v
    finally:
        v.stop()


@pytest.fixture
def client(view: SceneView) -> Iterator[Recorder]:
    rec = Recorder()
    t = threading.Thread(target=_run_client, args=(f"ws://127.0.0.1:{view.port}", rec), daemon=True)
    t.start()
    assert rec.replay_done.wait(10.0), f"no scene replay from the viser server: {rec.error}"
    yield rec
    rec.stop.set()
    t.join(5.0)
    assert not rec.error, rec.error
