from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.fc.handover import ZERO_OFFSET, HandoverBlend

S = 1_000_000_000


def test_no_blend_is_zero():
    assert HandoverBlend(5.0).offset(123) == ZERO_OFFSET


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.5, 20))
def test_blend_is_continuous_and_its_rate_matches(dn: float, de: float, blend_s: float):
    b = HandoverBlend(blend_s)
    b.begin(10 * S, (dn, de), (0.0, 0.0))
    start = b.offset(10 * S)
    assert (start.north_m, start.east_m) == pytest.approx((dn, de))
    step_ns = 100_000_000
    prev = start
    for k in range(1, int(blend_s * 10)):
        cur = b.offset(10 * S + k * step_ns)
        # position change over a step equals the reported rate times the step
        assert cur.north_m - prev.north_m == pytest.approx(cur.v_north_m_s * 0.1, abs=1e-6)
        assert cur.east_m - prev.east_m == pytest.approx(cur.v_east_m_s * 0.1, abs=1e-6)
        prev = cur
    end = b.offset(10 * S + round(blend_s * S) + 1)
    assert (end.north_m, end.east_m, end.v_north_m_s) == pytest.approx((0.0, 0.0, 0.0))
    assert b.done(10 * S + round(blend_s * S))


def test_zero_length_blend_jumps_to_end():
    b = HandoverBlend(0.0)
    b.begin(0, (4.0, 0.0), (1.0, 2.0))
    assert (b.offset(0).north_m, b.offset(0).east_m) == (1.0, 2.0)


def test_retarget_moves_the_end_and_keeps_the_start():
    b = HandoverBlend(8.0)
    b.begin(0, (2.0, -1.0), (0.5, 0.5))
    b.retarget((1.0, 1.0))
    assert (b.offset(0).north_m, b.offset(0).east_m) == pytest.approx((2.0, -1.0))
    end = b.offset(8 * S)
    assert (end.north_m, end.east_m) == pytest.approx((1.0, 1.0))
    assert not b.done(4 * S)
    assert b.done(8 * S)
