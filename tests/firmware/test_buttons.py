"""The button-box firmware on the emulated ATmega2560, read by the station's own link.

SPEC §5: BUTTONS frames at a steady 200 Hz by default and at once on a change of the mask (the station
takes 100 ms of silence as stale input). The debounce time is the firmware's own constant, read from its
source; every time is device time (t_us, cycles).
"""

from __future__ import annotations

import queue
import time

import numpy as np

from hardware import protocol
from hardware.firmware.sim import cycles_to_us
from hardware.link import SerialLink
from tests.firmware.conftest import firmware_define, wait_for

DEFAULT_RATE_HZ = 200  # SPEC §5
DEBOUNCE_US = firmware_define("buttons.c", "BUTTONS_DEBOUNCE_MS") * 1000
TICK_US = 1e6 / firmware_define("buttons.c", "BUTTONS_TICK_HZ")  # the pins are sampled once a tick
STALE_US = 100_000  # SPEC §9: no fresh frame for 100 ms is stale input
# avr-libc's startup (copying .data, clearing .bss) runs before main() starts Timer3: about 2 000 cycles
MICROS_START_US = 200


def link_to(board) -> SerialLink:
    link = SerialLink(board.port, kind=protocol.KIND_BUTTONS, name="buttons").start()
    wait_for(lambda: link.connected)
    return link


def frames_until(q: queue.Queue, pred, *, limit: int = 5000) -> list[protocol.Buttons]:
    out: list[protocol.Buttons] = []
    deadline = time.monotonic() + 60
    while not (out and pred(out[-1])):
        assert len(out) < limit and time.monotonic() < deadline, "the frame never came"
        try:
            out.append(q.get(timeout=1).msg)
        except queue.Empty:
            continue
    return out


def test_info_and_a_steady_200hz_stream_while_nothing_and_something_is_held(buttons_board) -> None:
    link = link_to(buttons_board)
    q = link.subscribe()
    try:
        assert link.device == protocol.Info(protocol=1, kind=protocol.KIND_BUTTONS, rate_hz=DEFAULT_RATE_HZ,
                                            channels=6, firmware="mega-buttons-1.0")
        got = frames_until(q, lambda f: True, limit=1)
        got += frames_until(q, lambda f: f.t_us - got[0].t_us >= 2_000_000)  # two seconds, nothing held
        buttons_board.set_buttons(protocol.BUTTON_FORWARD | protocol.BUTTON_UP)
        held = frames_until(q, lambda f: f.mask == protocol.BUTTON_FORWARD | protocol.BUTTON_UP)
        t_held = held[-1].t_us
        held = frames_until(q, lambda f: f.t_us - t_held >= 1_000_000)  # one second held
        for frames, mask in ((got, 0), (held, protocol.BUTTON_FORWARD | protocol.BUTTON_UP)):
            t_us = np.array([f.t_us for f in frames], np.int64)
            assert {f.mask for f in frames} == {mask}
            assert np.all(np.diff([f.seq for f in frames]) == 1)
            rate = (len(frames) - 1) / ((t_us[-1] - t_us[0]) / 1e6)
            assert abs(rate - DEFAULT_RATE_HZ) <= 0.01 * DEFAULT_RATE_HZ, rate
            assert np.max(np.diff(t_us)) < STALE_US / 10  # never anywhere near stale
        st = link.status()
        assert st.lost == 0 and st.crc_errors == 0 and st.decode_errors == 0
    finally:
        link.stop()


def test_the_mask_follows_the_pins_within_the_debounce_time_and_is_sent_at_once(buttons_board) -> None:
    link = link_to(buttons_board)
    q = link.subscribe()
    try:
        masks = [1 << i for i in range(6)] + [protocol.BUTTON_LEFT | protocol.BUTTON_DOWN, 0x3F, 0]
        for mask in masks:
            applied_us = cycles_to_us(buttons_board.set_buttons(mask))
            first = frames_until(q, lambda f, m=mask: f.mask == m)[-1]
            delay_us = first.t_us - applied_us
            # a change is accepted on the DEBOUNCE-th sample in a row that sees it (samples a tick apart,
            # so DEBOUNCE - 1 ticks after the first, plus the wait for that first sample) and sent in that
            # tick, not at the next steady frame (5 ms away at 200 Hz). t_us starts when the firmware
            # starts its clock, after the C startup code: up to MICROS_START_US behind cycle / 16.
            lo = DEBOUNCE_US - TICK_US - MICROS_START_US
            assert lo <= delay_us <= DEBOUNCE_US + 100, (mask, delay_us)
        assert link.status().lost == 0
    finally:
        link.stop()


def test_a_bounce_shorter_than_the_debounce_time_never_reaches_the_host(buttons_board) -> None:
    link = link_to(buttons_board)
    q = link.subscribe()
    try:
        seen_glitch = False
        for _ in range(5):
            pressed_us = cycles_to_us(buttons_board.set_buttons(protocol.BUTTON_RIGHT))
            released_us = cycles_to_us(buttons_board.set_buttons(0))
            held_us = released_us - pressed_us
            # the pair of commands is usually applied within a few ms of device time; judge by what the
            # harness reports, not by what was meant
            tail = frames_until(q, lambda f, t=released_us: f.t_us > t + DEBOUNCE_US + 2 * TICK_US)
            glitch = any(f.mask for f in tail)
            if held_us < DEBOUNCE_US - TICK_US:
                assert not glitch, held_us
            elif held_us > DEBOUNCE_US + TICK_US:
                assert glitch, held_us
            seen_glitch |= glitch
        assert tail[-1].mask == 0
    finally:
        link.stop()
