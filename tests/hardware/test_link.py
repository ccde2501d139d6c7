"""The serial link against real device processes behind real ptys (and a TCP URL).

Each test runs for both links: `SerialLink` (a reader thread, the thread loop's) and `PolledLink` (read
on readiness by a poller, the control process's), which must behave alike; the ones a loop clocked by the
arm depends on run a third time on `ClockedLink` (drained once per 4 ms controller message)."""

from __future__ import annotations

import contextlib
import os
import pty
import signal
import socket
import threading
import time
import tty

import pytest
import serial

from hardware import protocol
from hardware.link import SerialLink
from hardware.polled import PolledLink
from tests.hardware import spec_reference as spec
from tests.hardware.clocked import ClockedLink
from tests.hardware.conftest import wait_for

pytestmark = pytest.mark.integration  # devices behind real ptys at 1 kHz


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_buttons_device_connects_and_reports_its_info(buttons_device, link_cls):
    with link_cls(buttons_device.url, kind=protocol.KIND_BUTTONS, name="buttons") as link:
        wait_for(lambda: link.connected, 5)
        st = link.status()
        assert st.device == {"protocol": 1, "kind": 2, "rate_hz": 500, "channels": 6,
                             "firmware": "vbuttons-1.0"}
        buttons_device.command(mask=protocol.BUTTON_LEFT | protocol.BUTTON_UP)
        wait_for(lambda: link.latest is not None and link.latest.msg.mask == 0b010100, 2)


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink, ClockedLink], ids=["thread", "polled", "clocked"])
def test_pedal_at_1khz_for_5s_loses_no_frame(pedal_device, link_cls):
    """5 s of the device's own clock (its frames' t_us), however long a loaded host takes to give them:
    a stall of the device or the reader delays frames (the device catches up in a burst) but the link
    loses none. A frame is missing only when the device could not write it (a host that read nothing for
    longer than the pty's buffer holds, the device's own `frames_dropped`); on an idle host, none is."""
    got: list = []

    def five_device_seconds() -> bool:
        while not q.empty():
            got.append(q.get_nowait())
        return len(got) > 1 and ((got[-1].msg.t_us - got[0].msg.t_us) & 0xFFFFFFFF) >= 5_000_000

    with link_cls(pedal_device.url, kind=protocol.KIND_PEDAL) as link:
        wait_for(lambda: link.connected, 10)
        device_before = pedal_device.command()["frames_dropped"]
        lost_before = link.status().lost
        q = link.subscribe()
        wait_for(five_device_seconds, 120)
        link.unsubscribe(q)
        st = link.status()
        device_dropped = pedal_device.command()["frames_dropped"] - device_before
    seqs = [tm.msg.seq for tm in got]
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), "in order"
    assert gaps <= device_dropped, f"{gaps} frames missing, the device dropped {device_dropped} unwritten"
    assert st.lost - lost_before <= device_dropped, "the link counts as lost only what never came"
    assert len(seqs) + gaps >= 4500, "a 1 kHz device sends about 5000 frames in 5 s of its clock"
    assert st.crc_errors == 0 and st.decode_errors == 0
    assert 900 <= st.rate_hz <= 1100 or device_dropped > 0
    stamps = [tm.t_ns for tm in got]
    assert stamps == sorted(stamps), "arrival stamps are monotonic"


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink, ClockedLink], ids=["thread", "polled", "clocked"])
def test_unplug_is_reported_within_200ms_and_samples_flow_after_replug(pedal_device, link_cls):
    with link_cls(pedal_device.url, kind=protocol.KIND_PEDAL, retry_s=0.5) as link:
        wait_for(lambda: link.connected, 10)
        pedal_device.command(action="unplug")
        took = wait_for(lambda: not link.connected, 1.0, step=0.001)
        assert took < 0.2
        assert not link.is_fresh()
        time.sleep(0.3)
        pedal_device.command(action="replug")
        wait_for(lambda: link.connected, 3.0)
        seq_after = link.latest.msg.seq if link.latest else None
        wait_for(lambda: link.latest is not None and link.latest.msg.seq != seq_after, 1.0)
        st = link.status()
        assert st.reconnects == 1
        # the rebooted device restarts seq at 0: not counted as loss
        assert st.lost == 0


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_unplug_by_signal_on_the_stable_link_path(buttons_device, link_cls):
    with link_cls(buttons_device.url, kind=protocol.KIND_BUTTONS, retry_s=0.2) as link:
        wait_for(lambda: link.connected, 5)
        os.kill(buttons_device.proc.pid, signal.SIGUSR1)
        wait_for(lambda: not link.connected, 1.0)
        assert not os.path.exists(buttons_device.url), "an unplugged device has no by-id link"
        os.kill(buttons_device.proc.pid, signal.SIGUSR2)
        wait_for(lambda: link.connected, 3.0)


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink, ClockedLink], ids=["thread", "polled", "clocked"])
def test_stale_input_when_the_device_stops_sending(pedal_device, link_cls):
    with link_cls(pedal_device.url, kind=protocol.KIND_PEDAL, stale_after_s=0.1) as link:
        wait_for(lambda: link.connected and link.is_fresh(), 10)
        os.kill(pedal_device.proc.pid, signal.SIGSTOP)
        try:
            wait_for(lambda: not link.is_fresh(), 1.0, step=0.001)
            # stale exactly when its newest frame is 100 ms old, on the link's own arrival stamps (how long
            # after the SIGSTOP that is depends on how far behind the reader was: a wall-clock bound would
            # measure the host); the same frame 1 ms younger is still fresh
            last = link.latest
            assert last is not None
            assert not link.is_fresh(last.t_ns + 100_000_000 + 1) and link.is_fresh(last.t_ns + 99_000_000)
            assert time.monotonic_ns() - last.t_ns > 100_000_000, "no frame came for the 100 ms"
            assert link.connected, "a silent device is stale, not unplugged"
        finally:
            os.kill(pedal_device.proc.pid, signal.SIGCONT)
        wait_for(lambda: link.is_fresh(), 2.0)


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink, ClockedLink], ids=["thread", "polled", "clocked"])
def test_injected_corruption_gives_exact_counters(buttons_device, link_cls):
    with link_cls(buttons_device.url, kind=protocol.KIND_BUTTONS) as link:
        wait_for(lambda: link.connected, 5)
        time.sleep(0.2)
        before = link.status()
        assert (before.lost, before.crc_errors, before.decode_errors, before.unknown_types) == (0, 0, 0, 0)
        for kind, n in (("crc", 3), ("drop", 4), ("unknown", 2), ("garbage", 1), ("truncate", 2)):
            buttons_device.command(action="inject", kind=kind, count=n)
            time.sleep(0.05)
        time.sleep(0.3)
        st = link.status()
    assert st.crc_errors == 3
    assert st.unknown_types == 2
    assert st.decode_errors == 1 + 2  # the garbage frame and the two truncated ones
    # each corrupted or dropped data frame is also a missing seq: 3 crc + 4 dropped + 2 truncated
    assert st.lost == 3 + 4 + 2


class _SpecDevice:
    """A SPEC-conformant device written only from SPEC §5 (tests/hardware/spec_reference.py),
    writing a scripted byte stream into a real pty."""

    def __init__(self, stream: bytes, *, answer_info: bytes) -> None:
        self.master, slave = pty.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        self.stream = stream
        self.info = answer_info
        self.done = threading.Event()

    def serve(self) -> None:
        # wait for the host's REQUEST_INFO, answer INFO, then play the stream in small chunks
        dec = spec.SpecDecoder()
        deadline = time.monotonic() + 5
        asked = False
        while time.monotonic() < deadline and not asked:
            try:
                data = os.read(self.master, 256)
            except OSError:
                time.sleep(0.01)
                continue
            asked = any(t == protocol.REQUEST_INFO for t, _ in dec.feed(data))
        os.write(self.master, self.info)
        for i in range(0, len(self.stream), 37):
            os.write(self.master, self.stream[i:i + 37])
            time.sleep(0.0005)
        self.done.set()


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_station_reports_exact_counters_for_any_spec_conformant_device(link_cls):
    frames = []
    expected_lost = 0
    seq = 0
    for i in range(300):
        adc = [(i * 7 + c) % 1024 for c in range(8)]
        if i % 50 == 10:  # bad CRC: flip a bit of the CRC byte inside the body before stuffing
            body = bytes([0x01]) + seq.to_bytes(4, "little") + (i * 1000).to_bytes(4, "little") + b"".join(
                a.to_bytes(2, "little") for a in adc)
            bad = body + (spec.crc16(body) ^ 0x8000).to_bytes(2, "little")
            frames.append(spec.cobs_stuff(bad) + b"\x00")
            expected_lost += 1
        elif i % 50 == 20:  # lost on the wire: seq skips 3
            seq += 3
            expected_lost += 3
            frames.append(spec.encode_sample(seq, i * 1000, adc))
        elif i % 50 == 30:  # line noise: a run of bytes that is no valid COBS frame
            frames.append(b"\x05\x01\x02\x00")
            frames.append(spec.encode_sample(seq, i * 1000, adc))
        else:
            frames.append(spec.encode_sample(seq, i * 1000, adc))
        seq += 1
    dev = _SpecDevice(b"".join(frames), answer_info=spec.encode_info(1, 1000, 8, "spec-ref"))
    t = threading.Thread(target=dev.serve, daemon=True)
    with link_cls(dev.path, kind=protocol.KIND_PEDAL, stale_after_s=0.5) as link:
        t.start()
        assert dev.done.wait(10)
        time.sleep(0.2)
        st = link.status()
    os.close(dev.master)
    assert st.device["firmware"] == "spec-ref"
    assert st.crc_errors == 6
    assert st.decode_errors == 6
    assert st.lost == expected_lost == 6 + 6 * 3


def test_a_spec_only_decoder_reads_the_virtual_pedal_at_1khz(pedal_device):
    ser = serial.serial_for_url(pedal_device.url, baudrate=500_000, timeout=0.05)
    dec = spec.SpecDecoder()
    got = []
    try:
        ser.write(spec.encode_request_info())
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            got += dec.feed(ser.read(max(1, ser.in_waiting)))
    finally:
        ser.close()
    samples = [f for t, f in got if t == protocol.SAMPLE]
    infos = [f for t, f in got if t == protocol.INFO]
    assert infos and all(f["rate_hz"] == 1000 for f in infos)
    # three seconds of frames, none lost, on the device's own rising clock; how many of the 3 000 a loaded
    # host lets the device send in those seconds is its rate, a benchmark's figure (bench_vpedal, bench_link)
    assert len(samples) >= 1000
    assert dec.crc_errors == 0 and dec.gaps == 0
    assert all(b["t_us"] > a["t_us"] for a, b in zip(samples, samples[1:], strict=False))
    assert all(len(f["adc"]) == 8 and all(0 <= a <= 1023 for a in f["adc"]) for f in samples)


def test_a_clocked_link_reads_at_each_message_and_dates_frames_by_the_device_clock(pedal_device):
    """A loop clocked by the arm reads the pedal when a controller message comes, not when a frame does:
    the frames of one read are stamped back from it by their device times (1 ms apart at 1 kHz, exactly),
    never later than the read, and the link woke about once per 4 ms message for four frames."""
    got: list = []
    with ClockedLink(pedal_device.url, kind=protocol.KIND_PEDAL) as link:
        wait_for(lambda: link.connected, 10)
        q = link.subscribe()
        drains_before = link.drains

        def one_device_second() -> bool:
            while not q.empty():
                got.append(q.get_nowait())
            return len(got) > 1 and ((got[-1].msg.t_us - got[0].msg.t_us) & 0xFFFFFFFF) >= 1_000_000

        wait_for(one_device_second, 60)
        drains = link.drains - drains_before
        read_by = time.monotonic_ns()
    pairs = list(zip(got, got[1:], strict=False))
    same_read = [b.t_ns - a.t_ns == ((b.msg.t_us - a.msg.t_us) & 0xFFFFFFFF) * 1000 for a, b in pairs]
    assert sum(same_read) >= len(pairs) / 2, "most frames share a read with the one before (4 per message)"
    assert drains < len(got) / 2, f"{drains} reads for {len(got)} frames: woken per frame, not per message"
    assert all(b.t_ns >= a.t_ns for a, b in pairs) and got[-1].t_ns <= read_by


def _listening_socket() -> tuple[socket.socket, int]:
    """A loopback TCP server socket (a ser2net-style bridge's) and its port."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    return srv, srv.getsockname()[1]


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_device_urls_work_too_a_tcp_serial_bridge(link_cls):
    """serial_for_url: a socket:// URL (a ser2net-style bridge) is read like a device path."""
    srv, port = _listening_socket()

    subscribed = threading.Event()  # the frames go out once the test's queue is there to receive them

    def bridge() -> None:
        conn, _ = srv.accept()
        with conn:
            conn.recv(64)  # REQUEST_INFO
            subscribed.wait(10)
            conn.sendall(spec.encode_info(2, 100, 6, "tcp-box"))
            for i in range(50):
                conn.sendall(spec.encode_buttons(i, i * 10_000, 1 << (i % 6)))
                time.sleep(0.002)
            time.sleep(0.5)

    threading.Thread(target=bridge, daemon=True).start()
    with link_cls(f"socket://127.0.0.1:{port}", kind=protocol.KIND_BUTTONS, name="buttons") as link:
        q = link.subscribe()
        subscribed.set()
        wait_for(lambda: link.connected, 5)
        wait_for(lambda: link.status().frames >= 50, 5)
        st = link.status()
    srv.close()
    assert st.device["firmware"] == "tcp-box" and st.lost == 0 and st.crc_errors == 0
    masks = [q.get_nowait().msg.mask for _ in range(q.qsize())]
    assert masks[:6] == [1, 2, 4, 8, 16, 32]


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_a_device_of_the_wrong_kind_is_refused(buttons_device, link_cls):
    with link_cls(buttons_device.url, kind=protocol.KIND_PEDAL, retry_s=0.2) as link:
        wait_for(lambda: link.status().last_error is not None and "kind" in link.status().last_error, 3)
        assert not link.connected


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink], ids=["thread", "polled"])
def test_a_missing_port_retries_without_hanging(tmp_path, link_cls):
    link = link_cls(str(tmp_path / "nothing"), kind=protocol.KIND_PEDAL, retry_s=0.1).start()
    try:
        wait_for(lambda: link.status().last_error is not None, 2)
        assert not link.connected
    finally:
        t0 = time.monotonic()
        link.stop()
        assert time.monotonic() - t0 < 1.0


@pytest.mark.parametrize("link_cls", [SerialLink, PolledLink, ClockedLink], ids=["thread", "polled", "clocked"])
def test_a_task_board_is_a_link_too_its_frames_and_set_leds(link_cls):
    """SPEC §5: a board (INFO kind 3) sends BOARD frames; the host's SET_LEDS reaches it as sent."""
    srv, port = _listening_socket()
    subscribed, checked = threading.Event(), threading.Event()
    heard = bytearray()

    def board() -> None:
        conn, _ = srv.accept()
        with conn:
            conn.settimeout(5)
            heard.extend(conn.recv(64))  # REQUEST_INFO
            subscribed.wait(10)
            conn.sendall(spec.encode_info(protocol.KIND_BOARD, 200, 5, "tcp-board"))
            for i in range(40):  # peg 1 pressed then released, its LED toggled; the wire touched at 20..29
                pressed = 1 if i % 10 == 5 else 0
                leds = 1 if i >= 5 else 0
                wire = 3 if 20 <= i < 30 else 0
                conn.sendall(spec.encode_board(i, i * 5000, pressed, leds, wire))
            while not checked.wait(0.01):  # SET_LEDS, as the station sends at a trial's start, is heard
                with contextlib.suppress(TimeoutError):
                    heard.extend(conn.recv(64))

    threading.Thread(target=board, daemon=True).start()
    with link_cls(f"socket://127.0.0.1:{port}", kind=protocol.KIND_BOARD, name="board") as link:
        q = link.subscribe()
        subscribed.set()
        wait_for(lambda: link.connected and link.status().frames >= 40, 5)
        assert link.send(protocol.SetLeds(protocol.PEG_MASK_ALL))
        wait_for(lambda: any(isinstance(m, protocol.SetLeds) for m in protocol.FrameDecoder().feed(bytes(heard))), 5)
        st = link.status()
        checked.set()
    srv.close()
    assert st.device["firmware"] == "tcp-board" and st.lost == 0 and st.crc_errors == 0
    # the link counts a frame before it hands it to the subscribers: take the 40 from the queue itself
    frames = [q.get(timeout=5).msg for _ in range(40)]
    assert q.empty()
    assert [f.seq for f in frames] == list(range(40))
    assert sum(1 for f in frames if f.pressed) == 4 and frames[-1].leds == 1
    assert [f.wire for f in frames[19:31]] == [0] + [3] * 10 + [0]
    assert protocol.SetLeds(protocol.PEG_MASK_ALL) in protocol.FrameDecoder().feed(bytes(heard))


def test_a_link_of_an_undefined_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="kind"):
        SerialLink("socket://127.0.0.1:9", kind=4)
