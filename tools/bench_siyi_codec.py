"""Benchmark the SIYI decoder: attitude frames (0x0D) per second on one core (median and p99 over runs).

Usage: python tools/bench_siyi_codec.py [--frames N] [--runs R] [--chunk BYTES]
(--chunk default 22: one UDP datagram)
"""

from __future__ import annotations

from codec_bench import run

from pbvs_companion.gimbal.siyi import Attitude, Decoder, Encoder


def _stream(n: int) -> bytes:
    enc = Encoder()
    return b"".join(enc.encode(Attitude((i % 2700) / 10 - 135.0, -45.0, 0.3, 12.5, -3.1, 0.0)) for i in range(n))


if __name__ == "__main__":
    raise SystemExit(run(__doc__, "0x0D", _stream, Decoder, chunk=22))
