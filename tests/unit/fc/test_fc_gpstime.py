from __future__ import annotations

import datetime as dt
import itertools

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


HOUR_US = 3_600_000_000


def _gps_ms(week_ms: tuple[int, int]) -> int:
    return week_ms[0] * 604_800_000 + week_ms[1]


def test_an_hour_back_glitch_is_ignored():
    # SYSTEM_TIME at 1 Hz; two of them an hour back (a glitch, or a hostile FC): never followed.
    clock = FcClock()
    unix0_us = _unix_ns(2026, 3, 1) // 1000
    out = []
    for i in range(10):
        t_host = i * 10**9
        unix_us = unix0_us + i * 1_000_000 - (HOUR_US if i in (4, 6) else 0)
        clock.observe(unix_us, t_host + 1_000_000)
        out.append(_gps_ms(clock.gps_week_ms(t_host + 500_000_000)))
    assert all(b - a == 1000 for a, b in itertools.pairwise(out)), out
    assert clock.glitches == 2
    assert clock.jumps == 0


def test_a_confirmed_jump_back_never_steps_gps_time_back():
    clock = FcClock()
    unix0_us = _unix_ns(2026, 3, 1) // 1000
    seen = []
    for i in range(12):
        t_host = i * 10**9
        back = HOUR_US if i >= 4 else 0  # the FC's clock really moved back an hour
        clock.observe(unix0_us + i * 1_000_000 - back, t_host)
        week_ms = clock.gps_week_ms(t_host + 1)
        if week_ms != (0, 0):
            seen.append(_gps_ms(week_ms))
    assert clock.jumps == 1
    assert seen == sorted(seen)
    assert len(seen) == 6  # known before the jump, and until the third sample confirmed it; then unknown


def test_a_confirmed_jump_forward_is_followed():
    clock = FcClock()
    unix0_us = _unix_ns(2026, 3, 1) // 1000
    for i in range(8):
        clock.observe(unix0_us + i * 1_000_000 + (HOUR_US if i >= 3 else 0), i * 10**9)
    assert clock.to_unix_ns(8 * 10**9) == (unix0_us + 8_000_000 + HOUR_US) * 1000


@given(st.lists(st.tuples(st.integers(-2 * HOUR_US, 2 * HOUR_US), st.integers(0, 50_000_000)), max_size=40))
def test_gps_time_never_goes_backwards_whatever_the_fc_says(samples: list[tuple[int, int]]):
    clock = FcClock()
    unix0_us = _unix_ns(2025, 6, 1) // 1000
    last = None
    for i, (offset_us, delay_ns) in enumerate(samples):
        t_host = i * 250_000_000
        clock.observe(unix0_us + t_host // 1000 + offset_us, t_host + delay_ns)
        week_ms = clock.gps_week_ms(t_host + delay_ns)
        if week_ms == (0, 0):
            continue
        now = _gps_ms(week_ms)
        assert last is None or now >= last
        last = now


def test_implausible_times_are_no_utc():
    clock = FcClock()
    clock.observe(2**64 - 1, 0)
    clock.observe(1, 0)
    assert not clock.valid
