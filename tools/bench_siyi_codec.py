"""Benchmark the SIYI decoder: attitude frames (0x0D) per second on one core (median and p99 over runs).

Usage: python tools/bench_siyi_codec.py [--frames N] [--runs R] [--chunk BYTES]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

from pbvs_companion.gimbal.siyi import Attitude, Decoder, Encoder

TARGET_FRAMES_S = 50_000


def _stream(n: int) -> bytes:
    enc = Encoder()
    return b"".join(enc.encode(Attitude((i % 2700) / 10 - 135.0, -45.0, 0.3, 12.5, -3.1, 0.0)) for i in range(n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--chunk", type=int, default=22, help="bytes per feed() call (22: one UDP datagram)")
    args = parser.parse_args()
    stream = _stream(args.frames)
    chunks = [stream[i : i + args.chunk] for i in range(0, len(stream), args.chunk)]
    rates = []
    for _ in range(args.runs):
        dec = Decoder()
        t0 = time.perf_counter()
        n = 0
        for chunk in chunks:
            n += len(dec.feed(chunk))
        elapsed = time.perf_counter() - t0
        assert n == args.frames, (n, args.frames)
        rates.append(n / elapsed)
    rates.sort()
    median = statistics.median(rates)
    p99 = rates[int(0.01 * len(rates))]  # from the slow end: 99 % of runs were at least this fast
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus, Python {platform.python_version()}"
    )
    print(
        f"frame: {len(stream) // args.frames} bytes, chunk {args.chunk} bytes, {args.frames} frames x {args.runs} runs"
    )
    print(f"decode 0x0D frames/s: median {median:,.0f}, p99 (slowest 1%) {p99:,.0f}; target >= {TARGET_FRAMES_S:,}")
    print("PASS" if p99 >= TARGET_FRAMES_S else "FAIL")
    return 0 if p99 >= TARGET_FRAMES_S else 1


if __name__ == "__main__":
    raise SystemExit(main())
