"""How fast FrameDecoder turns SAMPLE bytes into messages, next to a plain text-line parser.

SPEC §8 anchors: the pedal link (500 kbaud) carries about 1 700 frames/s, so the decoder must have
ample headroom on the station host. The plain alternative is the obvious one a Mega sketch invites:
"seq,t_us,a1,...,a8\\n" lines, split on b"\\n" and b"," and int()-ed, measured in the same run on the
same values and the same chunking, so the ratio holds across machines.
"""

from __future__ import annotations

import gc
import logging
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

from hardware.protocol import FrameDecoder, Sample, encode_frame

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DecoderBenchConfig:
    frames: int = 100_000  # about a minute of 1.7 kHz streaming: long enough to time, short on 2 shared cores
    min_chunk: int = 64  # a serial read returning a few frames
    max_chunk: int = 4096  # a read after the reader thread was late by ~80 ms at 500 kbaud
    repeats: int = 5  # best of: the machine is shared, the minimum is the least disturbed run
    seed: int = 0
    link_frames_per_s: float = 1700.0  # SPEC §8: what 500 kbaud carries


Values = tuple[int, int, tuple[int, ...]]


def _values(cfg: DecoderBenchConfig) -> list[Values]:
    rng = random.Random(cfg.seed)
    t_us = rng.randrange(2**32)
    out = []
    for seq in range(cfg.frames):
        t_us = (t_us + 1000) & 0xFFFFFFFF
        out.append((seq, t_us, tuple(rng.randrange(300, 700) for _ in range(8))))  # near rest, as in use
    return out


def _chunks(data: bytes, cfg: DecoderBenchConfig, rng: random.Random) -> list[bytes]:
    # Cut before timing so only parsing is measured.
    chunks = []
    pos = 0
    while pos < len(data):
        step = rng.randrange(cfg.min_chunk, cfg.max_chunk + 1)
        chunks.append(data[pos : pos + step])
        pos += step
    return chunks


def _decode_binary(chunks: list[bytes], sink: Callable[[list], object]) -> None:
    decoder = FrameDecoder()
    for chunk in chunks:
        sink(decoder.feed(chunk))


def _decode_text(chunks: list[bytes], sink: Callable[[list], object]) -> None:
    pending = b""
    for chunk in chunks:
        lines = (pending + chunk).split(b"\n")
        pending = lines.pop()
        batch = []
        for line in lines:
            fields = line.split(b",")
            if len(fields) != 10:
                continue
            v = [int(f) for f in fields]
            batch.append(Sample(v[0], v[1], tuple(v[2:])))
        sink(batch)


Parser = Callable[[list[bytes], Callable[[list], object]], None]


def _collect(parse: Parser, chunks: list[bytes]) -> list[Sample]:
    out: list[Sample] = []
    parse(chunks, out.extend)
    return out


def _timed(parse: Parser, chunks: list[bytes]) -> float:
    # The timed runs drop each batch like a streaming consumer would; keeping 100 000 objects alive
    # would mostly time the garbage collector walking them.
    gc.collect()
    t0 = time.perf_counter()
    parse(chunks, len)
    return time.perf_counter() - t0


def main(cfg: DecoderBenchConfig | None = None) -> None:
    cfg = cfg or DecoderBenchConfig()
    values = _values(cfg)
    expected = [Sample(seq, t_us, adc) for seq, t_us, adc in values]
    binary = b"".join(encode_frame(s) for s in expected)
    text = b"".join(f"{seq},{t_us},{','.join(map(str, adc))}\n".encode() for seq, t_us, adc in values)
    rng = random.Random(cfg.seed + 1)
    binary_chunks = _chunks(binary, cfg, rng)
    text_chunks = _chunks(text, cfg, rng)

    if _collect(_decode_binary, binary_chunks) != expected or _collect(_decode_text, text_chunks) != expected:
        raise RuntimeError("a parser returned different values from the ones encoded")
    # Alternate the two parsers so a burst of load from elsewhere on the machine hits both alike.
    binary_best = text_best = float("inf")
    for _ in range(cfg.repeats):
        binary_best = min(binary_best, _timed(_decode_binary, binary_chunks))
        text_best = min(text_best, _timed(_decode_text, text_chunks))
    binary_rate = cfg.frames / binary_best
    text_rate = cfg.frames / text_best

    print(f"{cfg.frames} SAMPLE frames, chunks {cfg.min_chunk}-{cfg.max_chunk} B, best of {cfg.repeats}")
    print(
        f"  FrameDecoder (COBS + CRC-16, {len(binary) / cfg.frames:.1f} B/frame): {binary_rate:12,.0f} frames/s"
    )
    print(
        f"  text lines   (split + int(),  {len(text) / cfg.frames:.1f} B/frame): {text_rate:12,.0f} frames/s"
    )
    print(f"  decoder / text parser: {binary_rate / text_rate:.2f}x")
    print(
        f"  decoder headroom over the {cfg.link_frames_per_s:,.0f} frames/s a 500 kbaud link carries: "
        f"{binary_rate / cfg.link_frames_per_s:,.0f}x"
    )


if __name__ == "__main__":
    main()
