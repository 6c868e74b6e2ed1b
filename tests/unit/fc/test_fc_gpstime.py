from __future__ import annotations

import datetime as dt

from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.fc.gpstime import FcClock, unix_ns_to_gps_week_ms


def _unix_ns(*args: int) -> int:
    return int(dt.datetime(*args, tzinfo=dt.UTC).timestamp()) * 10**9


def test_known_gps_times():
    # GPS epoch itself is week 0, ms 0 once the 18 leap seconds are removed.
    assert unix_ns_to_gps_week_ms(_unix_ns(1980, 1, 6) - 18 * 10**9) == (0, 0)
    # 2024-01-01 00:00:00 UTC was a Monday: 1 day + 18 s into GPS week 2295.
    assert unix_ns_to_gps_week_ms(_unix_ns(2024, 1, 1)) == (2295, (86_400 + 18) * 1000)


def test_clock_unknown_until_system_time():
    clock = FcClock()
    assert clock.gps_week_ms(123) == (0, 0)
    clock.observe(0, 10)  # FC without UTC
    assert not clock.valid


def test_clock_takes_least_delayed_sample():
    clock = FcClock()
    unix_us = _unix_ns(2024, 1, 1) // 1000
    clock.observe(unix_us, 1_000_000_000 + 30_000_000)  # arrived 30 ms late
    clock.observe(unix_us + 1_000_000, 2_000_000_000 + 2_000_000)  # arrived 2 ms late
    assert clock.to_unix_ns(3_000_000_000) == unix_us * 1000 + 2_000_000_000 - 2_000_000


@given(st.lists(st.integers(0, 50_000_000), min_size=2, max_size=30))
def test_mapping_never_goes_backwards(delays_ns: list[int]):
    clock = FcClock()
    unix0 = _unix_ns(2025, 6, 1)
    last = None
    for i, delay in enumerate(delays_ns):
        t_host = i * 100_000_000
        clock.observe((unix0 + t_host) // 1000, t_host + delay)
        mapped = clock.to_unix_ns(t_host + 1)
        assert mapped is not None
        if last is not None:
            assert mapped >= last
        last = mapped


def test_clock_step_restarts_mapping():
    clock = FcClock()
    clock.observe(1_000_000, 0)  # FC booted with a bogus 1970 clock
    later = _unix_ns(2024, 1, 1)
    clock.observe(later // 1000, 10**9)
    assert abs(clock.to_unix_ns(10**9) - later) < 10**6
