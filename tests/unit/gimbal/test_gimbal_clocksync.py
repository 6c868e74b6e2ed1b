"""Clock sync: MCU µs onto host ns through drift, jitter, spikes, wrap and restarts."""

from __future__ import annotations

import itertools
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.clocksync import ClockSync, ClockUnwrapper

WRAP = 1 << 32
PERIOD_NS = 5_000_000  # 200 Hz


def _run(
    drift_ppm: float,
    jitter_ms: float,
    *,
    seconds: float = 12.0,
    mcu_start_us: int = WRAP - 3_000_000,
    spike_prob: float = 0.0,
    seed: int = 1,
    exp_jitter: bool = False,
) -> list[tuple[float, int, int]]:
    """Return (t_s, mapped_ns, true_ns) for a 200 Hz stream; latency >= 0, as on a real link."""
    rng = random.Random(seed)
    cs = ClockSync()
    host0 = 1_000_000_000_000
    out = []
    for i in range(int(seconds * 200)):
        true_ns = host0 + i * PERIOD_NS
        mcu_us = int(mcu_start_us + i * 5000 * (1.0 + drift_ppm * 1e-6)) % WRAP
        delay_ns = rng.expovariate(1.0 / (jitter_ms * 0.5e6)) if exp_jitter else rng.uniform(0.0, jitter_ms * 1e6)
        if rng.random() < spike_prob:
            delay_ns += rng.uniform(5e6, 50e6)
        arrival = true_ns + int(delay_ns)
        mapped = cs.observe(mcu_us, arrival)
        assert mapped <= arrival
        out.append((i / 200.0, mapped, true_ns))
    return out


@pytest.mark.parametrize("drift_ppm", [100.0, -100.0, 0.0, 400.0])
def test_issue_target_100ppm_2ms_jitter_within_half_ms_after_5s(drift_ppm: float) -> None:
    worst_ns = max(abs(m - t) for ts, m, t in _run(drift_ppm, 2.0) if ts >= 5.0)
    assert worst_ns < 0.5e6


def test_robust_to_latency_spikes_and_heavy_tail() -> None:
    worst_ns = max(abs(m - t) for ts, m, t in _run(100.0, 2.0, spike_prob=0.05, exp_jitter=True) if ts >= 5.0)
    assert worst_ns < 0.5e6


def test_drift_is_estimated() -> None:
    cs = ClockSync()
    rng = random.Random(3)
    for i in range(200 * 10):
        cs.observe(int(i * 5000 * (1 + 150e-6)), 10**12 + i * PERIOD_NS + int(rng.uniform(0, 2e6)))
    # host = c + (1 + d) mcu: a fast MCU clock means negative d.
    assert cs.estimate.drift_ppm == pytest.approx(-150.0, abs=20.0)
    assert cs.estimate.synced


def test_mapping_survives_the_32_bit_wrap() -> None:
    # The stream starts 3 s before the wrap and runs 12 s: no jump at the wrap.
    results = _run(50.0, 1.0, mcu_start_us=WRAP - 3_000_000)
    steps = [b[1] - a[1] for a, b in itertools.pairwise(results)]
    assert min(steps) > 0
    assert max(steps) < 3 * PERIOD_NS


def test_mcu_restart_resets_and_recovers() -> None:
    cs = ClockSync()
    host0 = 10**12
    for i in range(1000):
        cs.observe(50_000_000 + i * 5000, host0 + i * PERIOD_NS)
    # The MCU reboots: its clock restarts near zero while the host goes on.
    base = host0 + 1000 * PERIOD_NS
    for i in range(400):
        mapped = cs.observe(1000 + i * 5000, base + i * PERIOD_NS + 100_000)
    assert cs.estimate.resets == 1
    assert abs(mapped - (base + 399 * PERIOD_NS)) < 0.2e6


def test_to_host_ns_before_and_after_observations() -> None:
    cs = ClockSync()
    assert cs.to_host_ns(123) is None
    cs.observe(1_000, 5_000_000)
    assert cs.to_host_ns(2_000) == 6_000_000


@given(start=st.integers(0, WRAP - 1), steps=st.lists(st.integers(-2000, 1_000_000), min_size=1, max_size=200))
def test_unwrapper_matches_true_counter(start: int, steps: list[int]) -> None:
    unwrap = ClockUnwrapper()
    assert unwrap.unwrap(start) == start
    newest = start
    for step in steps:
        # A small step back is a reordered sample: it unwraps just below the newest, not a wrap on.
        true = newest + step
        newest = max(newest, true)
        assert unwrap.unwrap(true % WRAP) == true


def test_a_late_burst_does_not_bend_the_fit() -> None:
    """A 1 s stall delivered in one burst (every frame of four bins late) must not move the drift
    or the mapping: it swung the drift to the 1000 ppm limit and put the mapping 5.7 ms off for
    the next 6 s (tools/gimbal_freeze.py, docs/faults.md)."""
    rng = random.Random(5)
    cs = ClockSync()
    host0 = 1_000_000_000_000
    stall = range(int(8.1 * 200), int(9.1 * 200))
    errors_ms = []
    for i in range(int(20.0 * 200)):
        true_ns = host0 + i * PERIOD_NS
        arrival = true_ns + int(rng.uniform(0.0, 1e6))
        if i in stall:
            arrival = host0 + stall[-1] * PERIOD_NS + 1_000_000 + (i - stall[0]) * 10_000  # all at the end
        mapped = cs.observe(int(i * 5000 * (1.0 + 50e-6)), arrival)
        if i / 200.0 >= 5.0:
            errors_ms.append(abs(mapped - true_ns) / 1e6)
    assert max(errors_ms) < 0.5, max(errors_ms)
    assert cs.estimate.drift_ppm == pytest.approx(-50.0, abs=30.0)
    assert cs.late_bins >= 3
