"""The decode benchmark both gimbal codecs share (tools/bench_gimbal_codec.py, tools/bench_siyi_codec.py).

Frames per second of one decoder over a pre-encoded stream fed in fixed chunks, on one core:
median and p99 (from the slow end) over runs, against a target.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

TARGET_FRAMES_S = 50_000


def run(doc: str, label: str, make_stream: Callable[[int], bytes], make_decoder: Callable[[], Any], chunk: int) -> int:
    """Parse the command line, bench ``make_decoder().feed`` on ``make_stream(frames)``; 0 if p99 meets the target."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--chunk", type=int, default=chunk, help=f"bytes per feed() call (default {chunk})")
    args = parser.parse_args()
    stream = make_stream(args.frames)
    chunks = [stream[i : i + args.chunk] for i in range(0, len(stream), args.chunk)]
    rates = []
    for _ in range(args.runs):
        dec = make_decoder()
        t0 = time.perf_counter()
        n = 0
        for part in chunks:
            n += len(dec.feed(part))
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
    print(f"decode {label} frames/s: median {median:,.0f}, p99 (slowest 1%) {p99:,.0f}; target >= {TARGET_FRAMES_S:,}")
    print("PASS" if p99 >= TARGET_FRAMES_S else "FAIL")
    return 0 if p99 >= TARGET_FRAMES_S else 1
