"""The calibration captures' samples at full rate: a device's frames into the capture running for it.

Why a module of its own: the station only wires it (a link, the recorder, the database, the tare); what
a capture keeps of each frame (the pedal's counts, tared newtons and statics signal, the button box's
masks) and when a capture begins and ends is this recorder's business, not the wiring's.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Literal

import numpy as np
from sqlalchemy.orm import Session

from app.db.models import CalibrationCapture
from app.db.recorder import Recorder, SampleRecord
from app.db.records import running_capture
from hardware.link import SerialLink
from hardware.pedal.geometry import PedalGeometry
from hardware.pedal.statics import command_matrix

log = logging.getLogger(__name__)


class CaptureRecorder:
    """Records a device at full rate into the calibration capture of its interface running in the database:
    the pedal's counts, tared newtons and statics signal, or the button box's masks (button rounds).

    The database is the truth: the experimenter starts and finishes captures through the study API, and
    this thread follows. Samples are tagged by time (the capture's monotonic start and end), so the
    poll interval loses nothing: the last second of samples is kept in a buffer until its capture is
    known. Runs on its own thread; only the recorder touches the disk.
    """

    POLL_S = 0.2
    HOLD_NS = 300_000_000  # keep samples this long before writing, so a capture's end is known first

    def __init__(self, link: SerialLink, *, recorder: Recorder, sessionmaker: Callable[[], Session],
                 tared: Callable[[np.ndarray], np.ndarray], geometry: PedalGeometry,
                 interface: Literal["pedal", "buttons"] = "pedal") -> None:
        self._link = link
        self.recorder = recorder
        self.sessionmaker = sessionmaker
        self.tared = tared
        self.geometry = geometry
        self.interface = interface
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf: deque = deque(maxlen=20_000)
        self._active: tuple[int, int] | None = None  # (capture id, started_ns)
        self._sent_ns = 0
        self.samples_recorded = 0

    def start(self) -> CaptureRecorder:
        self._q = self._link.subscribe(maxsize=50_000)
        self._thread = threading.Thread(target=self._run, name="capture-recorder", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3)
        self._link.unsubscribe(self._q)
        self._drain()
        if self._active is not None:  # the station stops during a capture: keep what it recorded
            try:
                self._flush(self._active[0], upto_ns=time.monotonic_ns())
            except Exception:
                log.exception("could not write the last samples of capture %s", self._active[0])

    def _drain(self) -> None:
        try:
            while True:
                self._buf.append(self._q.get_nowait())
        except queue.Empty:
            pass

    def _run(self) -> None:
        last_poll = 0.0
        while not self._stop.wait(0.05):
            self._drain()
            try:
                if time.monotonic() - last_poll >= self.POLL_S:
                    last_poll = time.monotonic()
                    self._poll()
                if self._active is not None:
                    self._flush(self._active[0], upto_ns=time.monotonic_ns() - self.HOLD_NS)
            except Exception:
                log.exception("capture recording failed; retrying")

    def _poll(self) -> None:
        with self.sessionmaker() as session:
            cap = running_capture(session)
            current = (cap.id, cap.started_ns) if cap is not None and cap.interface == self.interface else None
            if self._active is not None and current != self._active:
                done = session.get(CalibrationCapture, self._active[0])
                end = done.ended_ns if done is not None and done.ended_ns else time.monotonic_ns()
                self._flush(self._active[0], upto_ns=end)
                self._active = None
            if current is not None and self._active is None:
                self._active = current
                self._sent_ns = current[1] - 1

    def _flush(self, capture_id: int, *, upto_ns: int) -> None:
        buf = self._buf
        while buf and buf[0].t_ns <= self._sent_ns:
            buf.popleft()
        rows = []
        while buf and buf[0].t_ns <= upto_ns:
            rows.append(buf.popleft())
        if not rows:
            return
        recorder = self.recorder
        if self.interface == "buttons":
            for tm in rows:
                recorder.record_sample(SampleRecord(t_ns=tm.t_ns, seq=tm.msg.seq, buttons=(tm.msg.mask, None),
                                                    capture_id=capture_id))
            self.samples_recorded += len(rows)
            self._sent_ns = rows[-1].t_ns
            return
        counts = np.asarray([tm.msg.adc for tm in rows], float)
        tared = self.tared(counts)  # vectorised over rows
        # the statics command column, from the pedal's home linearisation (the fit reads the cells)
        signal = tared @ command_matrix(self.geometry)
        for tm, t, c in zip(rows, tared, signal, strict=True):
            recorder.record_sample(SampleRecord(t_ns=tm.t_ns, seq=tm.msg.seq, counts=tm.msg.adc, newtons=t,
                                                signal=c, capture_id=capture_id))
        self.samples_recorded += len(rows)
        self._sent_ns = rows[-1].t_ns
