"""Benchmark the gimbal decoder: IMU frames per second on one core (median and p99 over runs).

Usage: python tools/bench_gimbal_codec.py [--frames N] [--runs R] [--chunk BYTES]
(--chunk default 1024: a serial read)
"""

from __future__ import annotations

from codec_bench import run

from pbvs_companion.gimbal.protocol import Decoder, Encoder, WireImu


def _stream(n: int) -> bytes:
    enc = Encoder()
    return b"".join(
        enc.encode(WireImu(i * 5000, (0.1, -0.2, 9.8), (0.01, 0.02, -0.03), (30.0, -3.0, 29.8), 35.0)) for i in range(n)
    )


if __name__ == "__main__":
    raise SystemExit(run(__doc__, "IMU", _stream, Decoder, chunk=1024))
