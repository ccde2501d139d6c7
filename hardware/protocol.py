"""SPEC §5 wire protocol v1: COBS framing, CRC-16/CCITT-FALSE, frame bodies and a streaming decoder.

The firmware, the virtual devices and the station must agree on every byte, so this module is the one
place that knows the layout. It is pure (bytes in, values out, no I/O): it is tested on byte strings, and
the serial link only moves bytes (transport apart from framing).

Frame on the wire: ``COBS(body || crc16_le(body)) || 0x00``; body byte 0 is the type; all integers are
little-endian. The decoder checks, in this order: COBS structure, length for a known type, CRC, field
ranges. Anything that fails is counted in :class:`DecoderStats` and skipped; the stream resyncs at the
next 0x00.
"""

from __future__ import annotations

import binascii
import logging
import operator
import struct
from dataclasses import dataclass, field, replace

logger = logging.getLogger(__name__)

# Frame types (body byte 0). Device -> host:
SAMPLE = 0x01
BUTTONS = 0x02
BOARD = 0x03
INFO = 0x10
# Host -> device:
SET_RATE = 0x81
REQUEST_INFO = 0x82
SET_LEDS = 0x83

KIND_PEDAL = 1
KIND_BUTTONS = 2
KIND_BOARD = 3
KINDS = (KIND_PEDAL, KIND_BUTTONS, KIND_BOARD)
PROTOCOL_VERSION = 1

ADC_CHANNELS = 8  # channel i is load cell F(i+1)
ADC_MAX = 1023  # the Mega's ADC gives 10-bit counts
FIRMWARE_LEN = 16  # INFO firmware: char[16], NUL-padded

# BUTTONS mask bits (SPEC §5); bits 6 and 7 are not defined in v1 and must be zero.
BUTTON_FORWARD = 1 << 0
BUTTON_BACKWARD = 1 << 1
BUTTON_LEFT = 1 << 2
BUTTON_RIGHT = 1 << 3
BUTTON_UP = 1 << 4
BUTTON_DOWN = 1 << 5
BUTTON_MASK_ALL = 0x3F

# BOARD (SPEC §5): bit i of pressed and leds is peg i + 1's button and LED, pegs in the order of SPEC §2
# (60, 40, 35, 25, 20 mm); wire bit 0 is the ring touching the wire, bit 1 the buzzer sounding.
BOARD_PEGS = 5
PEG_MASK_ALL = (1 << BOARD_PEGS) - 1  # 0x1F
BOARD_RATE_HZ = 200  # SPEC §5: a board sends at 200 Hz, and at once on any change
WIRE_TOUCHING = 1 << 0
WIRE_BUZZER = 1 << 1
WIRE_MASK_ALL = WIRE_TOUCHING | WIRE_BUZZER

SEQ_MODULUS = 1 << 32  # seq is a u32 that wraps
# A forward seq step of half the counter range or more is read as a backwards jump: the device restarted
# its counter (reset, reconnect), which is not loss.
SEQ_RESET_THRESHOLD = 1 << 31

_U8 = 0xFF
_U16 = 0xFFFF
_U32 = 0xFFFFFFFF
_CRC_INIT = 0xFFFF

_SAMPLE_STRUCT = struct.Struct("<BII8H")
_SAMPLE_HEAD_STRUCT = struct.Struct("<BII")  # a SAMPLE body without its counts
_BUTTONS_STRUCT = struct.Struct("<BIIB")
_BOARD_STRUCT = struct.Struct("<BIIBBB")
_SET_LEDS_STRUCT = struct.Struct("<BB")
_INFO_STRUCT = struct.Struct("<BBBHB16s")
_SET_RATE_STRUCT = struct.Struct("<BH")
_REQUEST_INFO_STRUCT = struct.Struct("<B")
_CRC_STRUCT = struct.Struct("<H")

BODY_LENGTHS: dict[int, int] = {
    SAMPLE: _SAMPLE_STRUCT.size,  # 25
    BUTTONS: _BUTTONS_STRUCT.size,  # 10
    BOARD: _BOARD_STRUCT.size,  # 12
    INFO: _INFO_STRUCT.size,  # 22
    SET_RATE: _SET_RATE_STRUCT.size,  # 3
    REQUEST_INFO: _REQUEST_INFO_STRUCT.size,  # 1
    SET_LEDS: _SET_LEDS_STRUCT.size,  # 2
}
TYPE_NAMES: dict[int, str] = {
    SAMPLE: "SAMPLE",
    BUTTONS: "BUTTONS",
    BOARD: "BOARD",
    INFO: "INFO",
    SET_RATE: "SET_RATE",
    REQUEST_INFO: "REQUEST_INFO",
    SET_LEDS: "SET_LEDS",
}
# Longest v1 frame on the wire without its 0x00: body + crc + one COBS code byte (all frames < 254 bytes).
MAX_ENCODED_FRAME = max(BODY_LENGTHS.values()) + 2 + 1  # 28 (SAMPLE)
_SAMPLE_ENCODED = BODY_LENGTHS[SAMPLE] + 2 + 1  # 28

# Frames shorter than 254 decoded bytes need no 0xFF COBS blocks, which lets the decoder use a fast path.
_COBS_MAX_BLOCK = 0xFF
_COBS_CODE = tuple(bytes((n + 1,)) for n in range(_COBS_MAX_BLOCK - 1))  # code byte of a n-byte block
_ADC_BYTES = 2 * ADC_CHANNELS


class ProtocolError(ValueError):
    """A message cannot be encoded, or bytes are not a valid v1 frame/body."""


class UnknownTypeError(ProtocolError):
    """A body whose type byte is not a v1 frame type."""

    def __init__(self, type_code: int) -> None:
        super().__init__(f"unknown frame type 0x{type_code:02X}")
        self.type_code = type_code


@dataclass(frozen=True, slots=True)
class Sample:
    """One pedal scan: device seq, device micros() (wraps), 8 raw 10-bit counts, adc[i] = F(i+1)."""

    seq: int
    t_us: int
    adc: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class Buttons:
    """Button box state: device seq, device micros(), mask of held buttons (BUTTON_* bits)."""

    seq: int
    t_us: int
    mask: int


@dataclass(frozen=True, slots=True)
class Board:
    """Task board state: device seq, device micros(), the peg buttons held and the LEDs lit (bit i: peg
    i + 1), the wire bits (WIRE_TOUCHING, WIRE_BUZZER). The board toggles a peg's LED itself on each press
    and lights its LED and buzzer on wire contact; it sends at 200 Hz and at once on any change."""

    seq: int
    t_us: int
    pressed: int
    leds: int
    wire: int


@dataclass(frozen=True, slots=True)
class Info:
    """Device identity, sent at boot and on REQUEST_INFO; the station trusts samples only after it."""

    protocol: int
    kind: int
    rate_hz: int
    channels: int
    firmware: str


@dataclass(frozen=True, slots=True)
class SetRate:
    """Host -> device: set the frame rate in Hz."""

    rate_hz: int


@dataclass(frozen=True, slots=True)
class RequestInfo:
    """Host -> device: ask for an INFO frame."""


@dataclass(frozen=True, slots=True)
class SetLeds:
    """Host -> board: its LEDs at a trial's start (bit i: peg i + 1; all on or all off in A3.4.1)."""

    leds: int


Message = Sample | Buttons | Board | Info | SetRate | RequestInfo | SetLeds
DataMessage = Sample | Buttons | Board  # the frames a link publishes (each carries seq and t_us)
DATA_TYPE_OF_KIND: dict[int, type[Sample] | type[Buttons] | type[Board]] = {
    KIND_PEDAL: Sample, KIND_BUTTONS: Buttons, KIND_BOARD: Board,
}


@dataclass(slots=True)
class DecoderStats:
    """Running counters of a FrameDecoder; each is cumulative since the decoder was made."""

    frames_by_type: dict[int, int] = field(default_factory=dict)  # accepted frames per type code
    frames: int = 0  # accepted frames, all types
    lost: int = 0  # frames missing according to seq gaps (SAMPLE, BUTTONS and BOARD)
    lost_by_type: dict[int, int] = field(default_factory=dict)
    resets: int = 0  # seq went backwards (or jumped >= 2**31): the device restarted its counter
    crc_errors: int = 0  # well-formed frame of the right length whose CRC does not match
    decode_errors: int = 0  # bad COBS, too short, wrong length for its type, field out of range, over-long
    unknown_types: int = 0  # frame with a valid CRC but a type code v1 does not define (skipped)
    bytes: int = 0  # bytes fed
    joined_mid_frame: int = 0  # a stream joined mid-way began with a frame's tail, dropped (not an error)

    def copy(self) -> DecoderStats:
        """An independent snapshot (for handing to another thread)."""
        return replace(self, frames_by_type=dict(self.frames_by_type), lost_by_type=dict(self.lost_by_type))


# --- CRC ---------------------------------------------------------------------------------------------


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check(b"123456789") = 0x29B1.

    binascii.crc_hqx is CPython's table-driven C implementation of exactly this MSB-first 0x1021 CRC with
    the initial value passed in, so it is used instead of a Python byte loop.
    """
    return binascii.crc_hqx(data, _CRC_INIT)


# --- COBS --------------------------------------------------------------------------------------------


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing of ``data``; the result holds no 0x00 (no trailing 0x00 added).

    Byte-identical to the ``cobs`` package: a final run that exactly fills a 0xFF block gets no extra code.
    """
    segments = bytes(data).split(b"\x00")
    last = len(segments) - 1
    out = bytearray()
    for k, seg in enumerate(segments):
        n = len(seg)
        start = 0
        while n - start >= _COBS_MAX_BLOCK - 1:
            out.append(_COBS_MAX_BLOCK)
            out += seg[start : start + _COBS_MAX_BLOCK - 1]
            start += _COBS_MAX_BLOCK - 1
        if k == last and start == n and n > 0:
            break
        out.append(n - start + 1)
        out += seg[start:]
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode` (input without the trailing 0x00). Raises ProtocolError."""
    data = bytes(data)
    n = len(data)
    if n == 0:
        return b""
    if 0 in data:
        raise ProtocolError(
            f"COBS data contains a 0x00 byte at offset {data.index(0)} (0x00 only delimits frames)"
        )
    out = bytearray()
    i = 0
    while True:
        code = data[i]
        end = i + code
        if end > n:
            raise ProtocolError(
                f"COBS block at offset {i} claims {code - 1} data bytes but only {n - i - 1} remain"
            )
        out += data[i + 1 : end]
        if end == n:
            return bytes(out)
        if code != _COBS_MAX_BLOCK:
            out.append(0)
        i = end


# --- bodies ------------------------------------------------------------------------------------------


def _uint(name: str, value: object, maximum: int, minimum: int = 0) -> int:
    """value as an int in [minimum, maximum], else ProtocolError naming the field."""
    if isinstance(value, bool):
        raise ProtocolError(f"{name} must be an integer in [{minimum}, {maximum}], got bool {value!r}")
    try:
        # accepts numpy integers, refuses floats; any object may come in, the TypeError is the check
        v = operator.index(value)  # type: ignore[arg-type]  # value is deliberately untyped (object)
    except TypeError:
        raise ProtocolError(
            f"{name} must be an integer in [{minimum}, {maximum}], got {type(value).__name__} {value!r}"
        ) from None
    if not minimum <= v <= maximum:
        raise ProtocolError(f"{name} must be in [{minimum}, {maximum}], got {v}")
    return v


def _check_kind(kind: int) -> None:
    if kind not in KINDS:
        raise ProtocolError(f"Info.kind must be {KIND_PEDAL} (pedal), {KIND_BUTTONS} (buttons) or {KIND_BOARD} "
                            f"(board), got {kind}")


def encode_body(msg: Message) -> bytes:
    """The frame body (type byte first) of ``msg``; checks every field's range (ProtocolError)."""
    # Exact type checks (no subclasses); written as type(msg) is X so the type checker narrows msg.
    kind_of = type(msg)
    if type(msg) is Sample:
        seq = _uint("Sample.seq", msg.seq, _U32)
        t_us = _uint("Sample.t_us", msg.t_us, _U32)
        adc = msg.adc
        try:
            count = len(adc)
        except TypeError:
            raise ProtocolError(f"Sample.adc must be a sequence of {ADC_CHANNELS} counts") from None
        if count != ADC_CHANNELS:
            raise ProtocolError(f"Sample.adc must hold {ADC_CHANNELS} counts, got {count}")
        counts = [_uint(f"Sample.adc[{i}] (F{i + 1})", v, ADC_MAX) for i, v in enumerate(adc)]
        return _SAMPLE_STRUCT.pack(SAMPLE, seq, t_us, *counts)
    if type(msg) is Buttons:
        return _BUTTONS_STRUCT.pack(
            BUTTONS,
            _uint("Buttons.seq", msg.seq, _U32),
            _uint("Buttons.t_us", msg.t_us, _U32),
            _uint("Buttons.mask", msg.mask, BUTTON_MASK_ALL),
        )
    if type(msg) is Board:
        return _BOARD_STRUCT.pack(
            BOARD,
            _uint("Board.seq", msg.seq, _U32),
            _uint("Board.t_us", msg.t_us, _U32),
            _uint("Board.pressed", msg.pressed, PEG_MASK_ALL),
            _uint("Board.leds", msg.leds, PEG_MASK_ALL),
            _uint("Board.wire", msg.wire, WIRE_MASK_ALL),
        )
    if type(msg) is Info:
        kind = _uint("Info.kind", msg.kind, _U8)
        _check_kind(kind)
        if not isinstance(msg.firmware, str):
            raise ProtocolError(f"Info.firmware must be a str, got {type(msg.firmware).__name__}")
        try:
            firmware = msg.firmware.encode("ascii")
        except UnicodeEncodeError:
            raise ProtocolError(f"Info.firmware must be ASCII, got {msg.firmware!r}") from None
        if len(firmware) > FIRMWARE_LEN:
            raise ProtocolError(f"Info.firmware must be at most {FIRMWARE_LEN} bytes, got {len(firmware)}")
        if b"\x00" in firmware:
            raise ProtocolError("Info.firmware must not contain NUL (NUL is the padding)")
        return _INFO_STRUCT.pack(
            INFO,
            _uint("Info.protocol", msg.protocol, _U8),
            kind,
            _uint("Info.rate_hz", msg.rate_hz, _U16),
            _uint("Info.channels", msg.channels, _U8),
            firmware,  # struct "16s" NUL-pads
        )
    if type(msg) is SetRate:
        # A rate of 0 Hz would silence the device with no way to tell it from a dead link.
        return _SET_RATE_STRUCT.pack(SET_RATE, _uint("SetRate.rate_hz", msg.rate_hz, _U16, 1))
    if type(msg) is RequestInfo:
        return _REQUEST_INFO_STRUCT.pack(REQUEST_INFO)
    if type(msg) is SetLeds:
        return _SET_LEDS_STRUCT.pack(SET_LEDS, _uint("SetLeds.leds", msg.leds, PEG_MASK_ALL))
    raise ProtocolError(f"not a protocol message: {kind_of.__name__}")


def decode_body(body: bytes) -> Message:
    """The message in a frame body (CRC already checked). Raises ProtocolError / UnknownTypeError.

    Accepts exactly what :func:`encode_body` can produce, so encode(decode(b)) == b for every accepted b.
    """
    if len(body) == 0:
        raise ProtocolError("empty body: no type byte")
    t = body[0]
    expected = BODY_LENGTHS.get(t)
    if expected is None:
        raise UnknownTypeError(t)
    if len(body) != expected:
        raise ProtocolError(f"{TYPE_NAMES[t]} body must be {expected} bytes, got {len(body)}")
    if t == SAMPLE:
        v = _SAMPLE_STRUCT.unpack_from(body)
        adc = v[3:]
        if max(adc) > ADC_MAX:
            raise ProtocolError(f"SAMPLE adc counts must be 10-bit (<= {ADC_MAX}), got {list(adc)}")
        return Sample(v[1], v[2], adc)
    if t == BUTTONS:
        _, seq, t_us, mask = _BUTTONS_STRUCT.unpack_from(body)
        if mask & ~BUTTON_MASK_ALL:
            raise ProtocolError(f"BUTTONS mask 0x{mask:02X} sets bits beyond bit 5")
        return Buttons(seq, t_us, mask)
    if t == BOARD:
        _, seq, t_us, pressed, leds, wire = _BOARD_STRUCT.unpack_from(body)
        if (pressed | leds) & ~PEG_MASK_ALL:
            raise ProtocolError(f"BOARD pressed 0x{pressed:02X} / leds 0x{leds:02X} set bits beyond bit 4 (5 pegs)")
        if wire & ~WIRE_MASK_ALL:
            raise ProtocolError(f"BOARD wire 0x{wire:02X} sets bits beyond bit 1")
        return Board(seq, t_us, pressed, leds, wire)
    if t == INFO:
        _, protocol, kind, rate_hz, channels, raw_fw = _INFO_STRUCT.unpack_from(body)
        _check_kind(kind)
        text, _, padding = raw_fw.partition(b"\x00")
        if padding.strip(b"\x00"):
            raise ProtocolError(f"INFO firmware {raw_fw!r} is not NUL-padded (bytes after the first NUL)")
        try:
            firmware = text.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError(f"INFO firmware {raw_fw!r} is not ASCII") from None
        return Info(protocol, kind, rate_hz, channels, firmware)
    if t == SET_RATE:
        (_, rate_hz) = _SET_RATE_STRUCT.unpack_from(body)
        if rate_hz == 0:
            raise ProtocolError("SET_RATE rate_hz must be >= 1")
        return SetRate(rate_hz)
    if t == SET_LEDS:
        (_, leds) = _SET_LEDS_STRUCT.unpack_from(body)
        if leds & ~PEG_MASK_ALL:
            raise ProtocolError(f"SET_LEDS leds 0x{leds:02X} sets bits beyond bit 4 (5 pegs)")
        return SetLeds(leds)
    return RequestInfo()


def encode_frame(msg: Message) -> bytes:
    """The bytes to write: COBS(body || crc16 LE) + b"\\x00"."""
    body = encode_body(msg)
    return cobs_encode(body + _CRC_STRUCT.pack(binascii.crc_hqx(body, _CRC_INIT))) + b"\x00"


def encode_sample_frame(seq: int, t_us: int, adc_le: bytes) -> bytes:
    """``encode_frame(Sample(seq, t_us, adc))`` with the counts already packed as 8 little-endian u16.

    The same bytes, about six times cheaper: the virtual pedal sends one a millisecond and packs its
    counts a block of frames at a time. A SAMPLE is far shorter than a 254-byte COBS block, so its COBS
    is each run between zeros behind its length + 1. Ranges are checked as encode_body checks them
    (ProtocolError)."""
    if len(adc_le) != _ADC_BYTES:
        raise ProtocolError(f"Sample.adc must be {_ADC_BYTES} bytes ({ADC_CHANNELS} u16), got {len(adc_le)}")
    if max(adc_le[1::2]) > ADC_MAX >> 8:  # a high byte above 3 is a count above 1023
        counts = list(struct.unpack("<8H", adc_le))
        raise ProtocolError(f"Sample.adc counts must be 10-bit (<= {ADC_MAX}), got {counts}")
    try:
        body = _SAMPLE_HEAD_STRUCT.pack(SAMPLE, seq, t_us) + adc_le
    except struct.error:
        _uint("Sample.seq", seq, _U32)  # names the field that is out of range
        _uint("Sample.t_us", t_us, _U32)
        raise ProtocolError(f"Sample.seq and Sample.t_us must be u32, got {seq!r}, {t_us!r}") from None
    code = _COBS_CODE
    parts = (body + _CRC_STRUCT.pack(binascii.crc_hqx(body, _CRC_INIT))).split(b"\x00")
    return b"".join([code[len(part)] + part for part in parts]) + b"\x00"


# --- streaming decoder -------------------------------------------------------------------------------


class FrameDecoder:
    """Turns a byte stream cut anywhere into messages, counting everything it has to drop.

    ``max_frame`` is the longest COBS-encoded frame (without its 0x00) worth buffering; a longer run of
    non-zero bytes is counted once as a decode error and discarded up to the next 0x00, so garbage cannot
    grow the buffer. Not thread-safe: one reader thread feeds it (``stats.copy()`` for others).
    """

    def __init__(self, *, max_frame: int = 64, joining: bool = False) -> None:
        """``joining``: the stream is picked up where it is (a port opened while the device streams), so
        the bytes before the first 0x00 may be the tail of a frame sent before: if they do not decode they
        are dropped without counting an error (counted in ``stats.joined_mid_frame``)."""
        if max_frame < MAX_ENCODED_FRAME:
            raise ValueError(
                f"max_frame must be >= {MAX_ENCODED_FRAME} (the longest v1 frame), got {max_frame}"
            )
        self.max_frame = max_frame
        self.stats = DecoderStats()
        self._pending = b""  # bytes of a frame whose 0x00 has not arrived yet
        self._discarding = False  # inside an over-long run: drop bytes up to the next 0x00
        self._joining = joining  # no 0x00 seen yet on a stream joined mid-way
        self._last_seq: dict[int, int] = {}

    def reset_sequences(self) -> None:
        """Forget the last seq of every type (after a reconnect the device's counter starts afresh)."""
        self._last_seq.clear()

    def discard_partial(self) -> None:
        """Drop a half-received frame (after a reconnect it would only merge with the new stream's first)."""
        self._pending = b""
        self._discarding = False

    def feed(self, chunk: bytes) -> list[Message]:
        """Decode every frame completed by ``chunk``; keep the unfinished tail for the next call."""
        stats = self.stats
        stats.bytes += len(chunk)
        if not chunk:
            return []
        if type(chunk) is not bytes:
            chunk = bytes(chunk)
        if self._discarding:
            cut = chunk.find(0)
            if cut < 0:
                return []
            chunk = chunk[cut + 1 :]
            self._discarding = False
        data = self._pending + chunk if self._pending else chunk
        parts = data.split(b"\x00")
        tail = parts.pop()
        if len(tail) > self.max_frame:
            stats.decode_errors += 1
            self._pending = b""
            self._discarding = True
        else:
            self._pending = tail
        if not parts:
            return []
        if self._joining:
            self._joining = False
            head = parts.pop(0)
            before = (stats.crc_errors, stats.decode_errors)
            got = self._decode_parts([head])
            if not got and head:  # the tail of a frame sent before the port was opened, not a corrupt frame
                stats.crc_errors, stats.decode_errors = before
                stats.joined_mid_frame += 1
            return got + self._decode_parts(parts) if parts else got
        return self._decode_parts(parts)

    def _seq_step(self, t: int, prev: int, seq: int) -> None:
        """Account for a seq that is not prev + 1 (rare: loss or a device restart)."""
        step = (seq - prev) & _U32
        stats = self.stats
        if 0 < step < SEQ_RESET_THRESHOLD:
            stats.lost += step - 1
            stats.lost_by_type[t] = stats.lost_by_type.get(t, 0) + step - 1
        else:
            stats.resets += 1
            logger.info("%s seq went from %d to %d: device counter restarted", TYPE_NAMES[t], prev, seq)

    def _decode_parts(self, parts: list[bytes]) -> list[Message]:
        # Hot loop: locals for everything, counters written back once at the end.
        out: list[Message] = []
        append = out.append
        crc_hqx = binascii.crc_hqx
        unpack_sample = _SAMPLE_STRUCT.unpack_from
        unpack_buttons = _BUTTONS_STRUCT.unpack_from
        body_lengths = BODY_LENGTHS
        max_frame = self.max_frame
        last_seq = self._last_seq
        seq_step = self._seq_step
        frames_by_type = self.stats.frames_by_type
        crc_errors = decode_errors = unknown = samples = 0

        for part in parts:
            n = len(part)
            if n < 4:  # shortest frame: code byte + 1-byte body + 2 crc bytes
                if n:
                    decode_errors += 1
                continue  # n == 0: two 0x00 in a row, an empty frame, ignored
            if n > max_frame:
                decode_errors += 1
                continue
            if n < _COBS_MAX_BLOCK:
                # No 0xFF block fits, so the decoded frame is part[1:] with each later code byte replaced
                # by 0x00: walk the code chain (one step per zero) instead of copying block by block.
                # The one walk of the decoder: every frame of the stream (SAMPLEs included) takes it.
                raw = bytearray(part)
                i = 0
                while True:
                    j = i + part[i]
                    if j >= n:
                        break
                    raw[j] = 0
                    i = j
                if j != n:
                    decode_errors += 1
                    continue
                # Fast path for the stream's bulk: a SAMPLE frame (28 encoded bytes, type byte SAMPLE).
                if n == _SAMPLE_ENCODED and raw[1] == SAMPLE:
                    if crc_hqx(raw[1:26], _CRC_INIT) != raw[26] | (raw[27] << 8):
                        crc_errors += 1
                        continue
                    v = unpack_sample(raw, 1)
                    adc = v[3:]
                    if max(adc) > ADC_MAX:
                        decode_errors += 1
                        continue
                    seq = v[1]
                    prev = last_seq.get(SAMPLE)
                    last_seq[SAMPLE] = seq
                    if prev is not None and seq != (prev + 1) & _U32:
                        seq_step(SAMPLE, prev, seq)
                    append(Sample(seq, v[2], adc))
                    samples += 1
                    continue
            else:
                try:
                    raw = bytearray(1) + cobs_decode(part)
                except ProtocolError:
                    decode_errors += 1
                    continue
            # raw[0] is a placeholder; the decoded frame is raw[1:], body raw[1:blen+1], crc after it.
            blen = len(raw) - 3
            if blen < 1:
                decode_errors += 1
                continue
            t = raw[1]
            expected = body_lengths.get(t)
            if expected is not None and blen != expected:
                decode_errors += 1
                continue
            if crc_hqx(raw[1 : blen + 1], _CRC_INIT) != raw[blen + 1] | (raw[blen + 2] << 8):
                crc_errors += 1
                continue
            if expected is None:
                unknown += 1
                continue
            if t == BUTTONS:
                _, seq, t_us, mask = unpack_buttons(raw, 1)
                if mask & ~BUTTON_MASK_ALL:
                    decode_errors += 1
                    continue
                prev = last_seq.get(BUTTONS)
                last_seq[BUTTONS] = seq
                if prev is not None and seq != (prev + 1) & _U32:
                    seq_step(BUTTONS, prev, seq)
                msg: Message = Buttons(seq, t_us, mask)
            else:
                try:
                    msg = decode_body(bytes(raw[1 : blen + 1]))  # a SAMPLE here has a wrong length
                except ProtocolError:
                    decode_errors += 1
                    continue
                if type(msg) is Board:
                    seq = msg.seq
                    prev = last_seq.get(BOARD)
                    last_seq[BOARD] = seq
                    if prev is not None and seq != (prev + 1) & _U32:
                        seq_step(BOARD, prev, seq)
            frames_by_type[t] = frames_by_type.get(t, 0) + 1
            append(msg)

        stats = self.stats
        if samples:
            frames_by_type[SAMPLE] = frames_by_type.get(SAMPLE, 0) + samples
        stats.frames += len(out)
        stats.crc_errors += crc_errors
        stats.decode_errors += decode_errors
        stats.unknown_types += unknown
        return out
