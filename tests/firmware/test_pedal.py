"""The pedal firmware on the emulated ATmega2560, read by the station's own link (hardware/link.py).

Numbers come from SPEC §5 (protocol, 1 kHz default, 10-bit counts), the ATmega2560's ADC (counts =
V x 1024 / Vref, 13 ADC clocks a conversion at 16 MHz / 128) and the harness's host buffer; time is the
device's (t_us, cycles), never the wall clock.
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np
import serial

from hardware import protocol
from hardware.firmware.sim import ADC_REF_MV, F_CPU_HZ, cycles_to_us
from hardware.link import SerialLink
from tests.firmware.conftest import device_s, firmware_define, wait_device, wait_for

DEFAULT_RATE_HZ = 1000  # SPEC §5/§8: the pedal streams at 1 kHz by default
# Eight channels of 13 ADC clocks, plus at most one clock to start each from the interrupt, at 125 kHz
ADC_SCAN_LIMIT_HZ = F_CPU_HZ / 128 / (8 * 14)
HOST_BUFFER = 4096  # harness.c: the bytes a host that does not read can leave waiting


def samples_from(q: queue.Queue, n: int) -> list[protocol.Sample]:
    out: list[protocol.Sample] = []
    deadline = time.monotonic() + 60
    while len(out) < n:
        assert time.monotonic() < deadline, f"only {len(out)} of {n} samples"
        try:
            out.append(q.get(timeout=1).msg)
        except queue.Empty:
            continue
    return out


def link_to(board) -> SerialLink:
    link = SerialLink(board.port, kind=protocol.KIND_PEDAL, name="pedal").start()
    wait_for(lambda: link.connected)
    return link


def test_the_station_link_reads_info_and_a_steady_1khz_stream_with_no_lost_frame(pedal_board) -> None:
    link = link_to(pedal_board)
    try:
        assert link.device == protocol.Info(protocol=1, kind=protocol.KIND_PEDAL, rate_hz=DEFAULT_RATE_HZ,
                                            channels=8, firmware="mega-pedal-1.0")
        q = link.subscribe()
        dropped_before = pedal_board.status()["frames_dropped"]
        got = samples_from(q, 3 * DEFAULT_RATE_HZ + 1)  # three seconds of device time
        dropped = pedal_board.status()["frames_dropped"] - dropped_before
        seq = np.array([s.seq for s in got], np.int64)
        t_us = np.array([s.t_us for s in got], np.int64)
        # every scan the Mega wrote arrives: a seq gap only where the host had no room for a frame (a loaded
        # machine stalled the link's reader past what the pty holds: the bridge counts each such frame)
        steps = np.diff(seq)
        assert np.all(steps >= 1) and int(np.sum(steps - 1)) <= dropped, (int(np.sum(steps - 1)), dropped)
        rate = (seq[-1] - seq[0]) / ((t_us[-1] - t_us[0]) / 1e6)  # scans per second of device time
        assert abs(rate - DEFAULT_RATE_HZ) <= 0.01 * DEFAULT_RATE_HZ, rate
        # the timer paces the scans, so the spacing holds scan by scan, not only on average
        assert np.all(np.abs(np.diff(t_us) / steps - 1e6 / DEFAULT_RATE_HZ) <= 0.01 * 1e6 / DEFAULT_RATE_HZ)
        st = link.status()
        assert st.lost <= pedal_board.status()["frames_dropped"], "each lost frame is one the Mega had no room for"
        assert st.crc_errors == 0 and st.decode_errors == 0 and st.unknown_types == 0
    finally:
        link.stop()


def test_counts_equal_the_injected_voltages_within_one_count(pedal_board) -> None:
    link = link_to(pedal_board)
    q = link.subscribe()
    try:
        rng = np.random.default_rng(2)
        sets = [np.zeros(8), np.full(8, ADC_REF_MV), np.linspace(0, ADC_REF_MV, 8),
                *(rng.uniform(0, ADC_REF_MV, 8) for _ in range(4))]
        for mv in sets:
            mv = np.rint(mv).astype(int)
            cycle = pedal_board.set_millivolts(dict(enumerate(mv.tolist())))
            applied_us = cycles_to_us(cycle) % 2**32
            # the first scan that starts after the inputs changed reads them
            while True:
                s = q.get(timeout=30).msg
                if s.t_us > applied_us:
                    break
            # ATmega2560 datasheet: ADC = Vin x 1024 / Vref, truncated to 10 bits
            want = np.minimum(np.floor(mv * 1024 / ADC_REF_MV), protocol.ADC_MAX)
            assert np.all(np.abs(np.asarray(s.adc) - want) <= 1), (mv, s.adc)
    finally:
        link.stop()


def test_set_rate_and_request_info_are_answered_and_the_rate_is_capped_at_what_the_adc_can_scan(pedal_board):
    link = link_to(pedal_board)
    q = link.subscribe()
    try:
        assert link.send(protocol.SetRate(500))
        wait_for(lambda: link.device is not None and link.device.rate_hz == 500)
        skip_until_us = cycles_to_us(pedal_board.status()["cycle"])
        while q.get(timeout=30).msg.t_us < skip_until_us:
            pass  # skip the scans of the old rate still in flight
        got = samples_from(q, 200)
        assert np.allclose(np.diff([s.t_us for s in got]), 2000, atol=20)  # 500 Hz by device time

        # far beyond the ADC: the firmware takes the fastest rate it can scan and says so in INFO
        assert link.send(protocol.SetRate(5000))
        wait_for(lambda: link.device is not None and link.device.rate_hz != 500)
        capped = link.device.rate_hz
        assert 1000 < capped <= ADC_SCAN_LIMIT_HZ
        skip_until_us = cycles_to_us(pedal_board.status()["cycle"])
        while q.get(timeout=30).msg.t_us < skip_until_us:
            pass
        dropped_before = pedal_board.status()["frames_dropped"]
        got = samples_from(q, 2 * capped)
        dropped = pedal_board.status()["frames_dropped"] - dropped_before
        t_us = np.array([s.t_us for s in got], np.int64)
        seq = np.array([s.seq for s in got], np.int64)
        # every scan written arrives; a gap only where the host had no room (counted by the bridge)
        assert np.all(np.diff(seq) >= 1) and int(np.sum(np.diff(seq) - 1)) <= dropped
        rate = (seq[-1] - seq[0]) / ((t_us[-1] - t_us[0]) / 1e6)  # scans per second of device time
        assert abs(rate - capped) <= 0.01 * capped, (rate, capped)
        assert link.status().lost <= pedal_board.status()["frames_dropped"]

        # a SET_RATE with a broken CRC is ignored: the rate stays
        body = bytes([protocol.SET_RATE]) + (200).to_bytes(2, "little")
        crc = (protocol.crc16_ccitt_false(body) ^ 0x8000).to_bytes(2, "little")
        link._ser.write(protocol.cobs_encode(body + crc) + b"\x00")  # the link has no API for bad frames
        wait_device(pedal_board, 0.05)
        assert link.device.rate_hz == capped
    finally:
        link.stop()


def test_request_info_is_answered_and_every_frame_is_the_python_encoders_bytes(pedal_board) -> None:
    pedal_board.set_millivolts({i: 600 * i for i in range(8)})
    with serial.Serial(pedal_board.port, 500_000, timeout=0.05) as ser:
        ser.reset_input_buffer()
        ser.write(protocol.encode_frame(protocol.RequestInfo()))
        raw = b""
        end = device_s(pedal_board) + 0.3
        while device_s(pedal_board) < end or len(raw) < 200 * 29:
            raw += ser.read(4096)
    frames = raw.split(b"\x00")[:-1]  # the last is unfinished
    msgs = [protocol.FrameDecoder().feed(f + b"\x00") for f in frames]
    if not msgs[0]:  # the flush may have cut the first frame
        frames, msgs = frames[1:], msgs[1:]
    assert all(len(m) == 1 for m in msgs), "every chunk between two 0x00 is one valid frame"
    infos = [m[0] for m in msgs if isinstance(m[0], protocol.Info)]
    assert infos == [protocol.Info(1, protocol.KIND_PEDAL, DEFAULT_RATE_HZ, 8, "mega-pedal-1.0")]
    for f, (m,) in zip(frames, msgs, strict=True):
        assert protocol.encode_frame(m) == f + b"\x00"  # byte for byte what the station would write
    samples = [m for (m,) in msgs if isinstance(m, protocol.Sample)]
    assert len(samples) >= 200
    assert {s.adc for s in samples} == {(0, 122, 245, 368, 491, 613, 736, 859)}  # floor(600 i x 1023 / 5000)


def test_a_host_that_stops_reading_sees_counted_gaps_and_no_corrupt_frame(pedal_board) -> None:
    dec = protocol.FrameDecoder()
    with serial.Serial(pedal_board.port, 500_000, timeout=0.02) as ser:
        ser.reset_input_buffer()
        end = device_s(pedal_board) + 0.2
        while device_s(pedal_board) < end:
            dec.feed(ser.read(4096))
        before = pedal_board.status()
        dec.feed(ser.read(4096))
        # stall for long enough that far more than the host buffer's worth of frames is produced
        stall_s = 3 * HOST_BUFFER / (29 * DEFAULT_RATE_HZ)
        wait_device(pedal_board, stall_s)
        end = device_s(pedal_board) + 0.3
        while device_s(pedal_board) < end:
            dec.feed(ser.read(4096))
        after = pedal_board.status()
        dec.feed(ser.read(4096))
    dropped = after["frames_dropped"] - before["frames_dropped"]
    assert dropped >= stall_s * DEFAULT_RATE_HZ - HOST_BUFFER / 29 - 10
    st = dec.stats
    assert st.lost == dropped, "each frame that found no room is one counted gap in seq"
    assert st.crc_errors == 0 and st.decode_errors == 0 and st.unknown_types == 0
    assert st.resets == 0
    assert firmware_define("pedal.c", "PEDAL_MAX_RATE_HZ") <= ADC_SCAN_LIMIT_HZ


def test_a_full_transmit_ring_drops_whole_frames_and_seq_still_counts(pedal_board) -> None:
    """Flood the board with REQUEST_INFO: each 5-byte request asks for a 26-byte INFO, five times what
    the line carries out, so the firmware's 256-byte ring fills and SAMPLE frames are dropped whole."""
    dec = protocol.FrameDecoder()
    request = protocol.encode_frame(protocol.RequestInfo())
    stop = threading.Event()
    with serial.Serial(pedal_board.port, 500_000, timeout=0.01) as ser:
        ser.reset_input_buffer()

        def read() -> None:  # the host keeps reading all the time, so the bridge never drops
            while not stop.is_set():
                dec.feed(ser.read(ser.in_waiting or 1))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            wait_device(pedal_board, 0.1)
            bridge_before = pedal_board.status()["frames_dropped"]
            lost_before = dec.stats.lost
            end = device_s(pedal_board) + 0.3
            while device_s(pedal_board) < end:
                ser.write(request * 20)
            wait_device(pedal_board, 0.2)  # the ring drains, the stream settles
            bridge_dropped = pedal_board.status()["frames_dropped"] - bridge_before
        finally:
            stop.set()
            reader.join(2)
    st = dec.stats
    assert bridge_dropped == 0, "the host kept reading: every loss is the firmware's own"
    assert st.frames_by_type.get(protocol.INFO, 0) > 100
    assert st.lost - lost_before > 0, "SAMPLE frames that found the ring full left gaps in seq"
    assert st.crc_errors == 0 and st.decode_errors == 0 and st.resets == 0
