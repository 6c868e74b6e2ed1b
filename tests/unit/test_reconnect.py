"""reconnect.py: the backoff's caps and jitter, the supervisor's transitions, cancel on stop."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.ratelog import LogLimiter
from pbvs_companion.reconnect import Backoff, LinkHealth, LinkState, RateWindow, ReconnectLogic, cancel_and_await

_LOG = logging.getLogger("test.reconnect")


@given(
    min_s=st.floats(1e-3, 1.0),
    factor=st.floats(1.0, 100.0),
    jitter=st.floats(0.0, 0.99),
    units=st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=1, max_size=40),
)
def test_backoff_doubles_to_its_cap_and_jitter_only_shortens(min_s, factor, jitter, units) -> None:
    max_s = min_s * factor
    it = iter(units)
    backoff = Backoff(min_s, max_s, jitter=jitter, random_unit=lambda: next(it))
    base = min_s
    for unit in units:
        delay = backoff.next_s()
        assert delay <= max_s * (1 + 1e-12)
        assert base * (1.0 - jitter) * (1 - 1e-12) <= delay <= base * (1 + 1e-12)
        assert delay == pytest.approx(base * (1.0 - jitter * unit))
        base = min(base * 2.0, max_s)
    backoff.reset()
    backoff._random_unit = lambda: 0.0
    assert backoff.next_s() == min_s


def test_backoff_reaches_the_cap_and_stays_there() -> None:
    backoff = Backoff(0.1, 1.0, jitter=0.0)
    delays = [backoff.next_s() for _ in range(8)]
    assert delays[:4] == pytest.approx([0.1, 0.2, 0.4, 0.8])
    assert delays[4:] == [1.0] * 4


@pytest.mark.parametrize(
    ("min_s", "max_s", "jitter"), [(0.0, 1.0, 0.1), (2.0, 1.0, 0.1), (0.1, 1.0, 1.0), (0.1, 1.0, -0.1)]
)
def test_backoff_refuses_bounds_that_cannot_work(min_s, max_s, jitter) -> None:
    with pytest.raises(ValueError, match="backoff"):
        Backoff(min_s, max_s, jitter=jitter)


@given(calls_ns=st.lists(st.integers(0, 10_000_000_000), min_size=1, max_size=60), burst=st.integers(1, 5))
def test_log_limiter_passes_at_most_burst_per_window(calls_ns, burst) -> None:
    limiter = LogLimiter(1.0, burst=burst)
    passed = [t for t in sorted(calls_ns) if limiter.ready(t)]
    assert limiter.suppressed == len(calls_ns) - len(passed)
    for i, t in enumerate(passed):
        # Within any window of 1 s that opened at a passed call, no more than ``burst`` pass.
        assert sum(1 for u in passed[i:] if u - t < 1_000_000_000) <= burst


class _Peer:
    """A scripted connection: ``opens`` says which attempts fail; ``serve`` comes up, then is lost."""

    def __init__(self, logic_holder: list[ReconnectLogic], fail_opens: set[int], up: bool = True) -> None:
        self._holder = logic_holder
        self.fail_opens = fail_opens
        self.up = up
        self.attempts = 0
        self.closed = 0
        self.serving = asyncio.Event()
        self.release = asyncio.Event()

    async def open(self) -> None:
        self.attempts += 1
        if self.attempts in self.fail_opens:
            raise OSError(f"attempt {self.attempts} refused")
        self._holder[0].set_state(LinkState.WAITING)

    async def serve(self) -> None:
        if self.up:
            self._holder[0].set_state(LinkState.UP)
        self.serving.set()
        await self.release.wait()
        self.release.clear()
        self.serving.clear()

    async def close(self) -> None:
        self.closed += 1


def _logic(peer: _Peer, holder: list[ReconnectLogic], backoff: Backoff, **options: Any) -> ReconnectLogic:
    logic = ReconnectLogic("test-link", _LOG, backoff, open=peer.open, serve=peer.serve, close=peer.close, **options)
    holder.append(logic)
    return logic


async def test_failed_opens_back_off_then_a_session_that_came_up_resets_the_backoff() -> None:
    holder: list[ReconnectLogic] = []
    peer = _Peer(holder, fail_opens={1, 2})
    delays: list[float] = []
    backoff = Backoff(0.01, 0.04, jitter=0.0)
    real_next = backoff.next_s

    def record() -> float:
        delays.append(real_next())
        return delays[-1]

    backoff.next_s = record  # type: ignore[method-assign]
    logic = _logic(peer, holder, backoff)
    await logic.start()
    try:
        await asyncio.wait_for(peer.serving.wait(), 2.0)
        assert logic.state is LinkState.UP
        assert logic.health() == LinkHealth(LinkState.UP, 1, 0, "open: attempt 2 refused")
        peer.release.set()  # the connection is lost
        assert await logic.wait_for_state(LinkState.UP, timeout_s=2.0)
        await asyncio.wait_for(peer.serving.wait(), 2.0)
    finally:
        await logic.stop()
    assert delays[:3] == pytest.approx([0.01, 0.02, 0.01])  # two failures, then reset by the good session
    assert logic.connects == 2
    assert logic.disconnects == 1  # the lost session (the one the stop closed is no disconnect)
    assert peer.closed == 2
    assert logic.state is LinkState.STOPPED


async def test_a_session_that_never_came_up_keeps_growing_the_backoff() -> None:
    holder: list[ReconnectLogic] = []
    peer = _Peer(holder, fail_opens=set(), up=False)
    logic = _logic(peer, holder, Backoff(0.01, 1.0, jitter=0.0))
    await logic.start()
    try:
        for _ in range(2):
            await asyncio.wait_for(peer.serving.wait(), 2.0)
            peer.release.set()
            await asyncio.sleep(0)
        await asyncio.wait_for(peer.serving.wait(), 2.0)
        assert logic.connects == 0
        assert logic.backoff.next_s() == pytest.approx(0.04)
    finally:
        await logic.stop()


async def test_start_twice_raises_and_stop_is_idempotent_and_cancels_the_session() -> None:
    holder: list[ReconnectLogic] = []
    peer = _Peer(holder, fail_opens=set())
    logic = _logic(peer, holder, Backoff(0.01, 0.1))
    await logic.start()
    with pytest.raises(RuntimeError, match="test-link already started"):
        await logic.start()
    await asyncio.wait_for(peer.serving.wait(), 2.0)
    task = logic.task
    assert task is not None
    await logic.stop()
    await logic.stop()
    assert task.cancelled()
    assert peer.closed == 1  # the session was closed on the way out
    assert logic.task is None
    assert logic.state is LinkState.STOPPED
    await logic.start()  # a stopped link starts again
    await asyncio.wait_for(peer.serving.wait(), 2.0)
    await logic.stop()


async def test_a_stale_link_that_resumes_is_no_new_connect() -> None:
    logic = ReconnectLogic("test-link", _LOG, Backoff(0.01, 0.1))
    for state in (LinkState.CONNECTING, LinkState.WAITING, LinkState.UP, LinkState.STALE, LinkState.UP):
        logic.set_state(state)
    assert logic.connects == 1
    logic.set_state(LinkState.WAITING)
    logic.set_state(LinkState.UP)
    assert logic.connects == 2
    assert logic.health().up


def test_transitions_are_logged_from_one_place_and_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    now = [0]
    logic = ReconnectLogic("flappy", _LOG, Backoff(0.01, 0.1), clock_ns=lambda: now[0])
    caplog.set_level(logging.INFO, logger=_LOG.name)
    for _ in range(100):
        logic.set_state(LinkState.UP)
        logic.set_state(LinkState.STALE)
        now[0] += 1_000_000
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "flappy stopped -> up"
    assert 1 <= len(lines) <= 8
    now[0] += 11_000_000_000
    logic.set_state(LinkState.UP)
    assert caplog.records[-1].getMessage() == f"flappy stale -> up ({200 - len(lines)} transitions not logged)"


def test_an_error_is_remembered_always_and_logged_once_a_minute(caplog: pytest.LogCaptureFixture) -> None:
    now = [0]
    logic = ReconnectLogic("test-link", _LOG, Backoff(0.01, 0.1), clock_ns=lambda: now[0])
    caplog.set_level(logging.WARNING, logger=_LOG.name)
    for _ in range(50):
        logic.note_error("port gone")
        now[0] += 100_000_000
    logic.note_error("another cause")
    assert logic.last_error == "another cause"
    assert [r.getMessage() for r in caplog.records] == ["test-link: port gone", "test-link: another cause"]
    now[0] += 60_000_000_000
    logic.note_error("port gone")
    assert caplog.records[-1].getMessage() == "test-link: port gone"


def test_steps_are_all_or_nothing() -> None:
    async def step() -> None:
        pass

    with pytest.raises(ValueError, match="open, serve and close"):
        ReconnectLogic("test-link", _LOG, Backoff(0.01, 0.1), open=step)


async def test_cancel_and_await_waits_for_every_task_and_keeps_their_errors_to_them() -> None:
    finished: list[str] = []

    async def slow(name: str) -> None:
        try:
            await asyncio.sleep(10)
        finally:
            await asyncio.sleep(0.01)  # cleanup that must complete before the caller goes on
            finished.append(name)

    async def broken() -> None:
        raise ValueError("its own")

    tasks = [asyncio.create_task(slow("a")), asyncio.create_task(broken()), asyncio.create_task(slow("b"))]
    await asyncio.sleep(0)
    await cancel_and_await(tasks)
    assert finished == ["a", "b"]
    assert all(t.done() for t in tasks)
    await cancel_and_await(None)


async def test_cancel_and_await_passes_the_callers_own_cancellation_on() -> None:
    stubborn = asyncio.create_task(_ignores_one_cancel())

    async def stopper() -> None:
        await cancel_and_await(stubborn)

    outer = asyncio.create_task(stopper())
    await asyncio.sleep(0.01)
    outer.cancel()
    with pytest.raises(asyncio.CancelledError):
        await outer
    assert stubborn.cancelled()


async def _ignores_one_cancel() -> None:
    try:
        await asyncio.sleep(10)
    except asyncio.CancelledError:
        await asyncio.sleep(10)  # slow to finish: the caller is cancelled meanwhile


async def test_stop_stops_even_when_a_step_swallows_the_cancel() -> None:
    # Python 3.11's asyncio.wait_for can lose a cancel that races a completing wait; the
    # supervisor must stop all the same rather than reconnect forever.
    serving = asyncio.Event()

    async def swallowing_serve() -> None:
        serving.set()
        try:
            await asyncio.sleep(10)
        except asyncio.CancelledError:
            return  # the cancel is lost here

    async def nothing() -> None:
        pass

    logic = ReconnectLogic(
        "test-link", _LOG, Backoff(0.001, 0.001), open=nothing, serve=swallowing_serve, close=nothing
    )
    await logic.start()
    await asyncio.wait_for(serving.wait(), 2.0)
    await asyncio.wait_for(logic.stop(), 2.0)
    assert logic.state is LinkState.STOPPED


async def test_a_device_that_reappears_ends_the_backoff_wait_at_once() -> None:
    # A re-plugged gimbal: its port was gone (opens fail), then its path is back: the link opens
    # it within a poll, not after the rest of a 10 s backoff.
    holder: list[ReconnectLogic] = []
    peer = _Peer(holder, fail_opens={1})
    present = [False]
    logic = _logic(peer, holder, Backoff(10.0, 10.0, jitter=0.0), reappeared=lambda: present[0])
    loop = asyncio.get_running_loop()
    await logic.start()
    try:
        await asyncio.sleep(0.2)
        assert peer.attempts == 1  # the first open failed; now waiting out the backoff
        present[0] = True
        t0 = loop.time()
        await asyncio.wait_for(peer.serving.wait(), 2.0)
        assert loop.time() - t0 < 1.0
        assert peer.attempts == 2
    finally:
        await logic.stop()


async def test_a_device_present_all_along_waits_the_whole_backoff() -> None:
    # Present but refusing to open (permissions, a busy port): no retry faster than the backoff.
    holder: list[ReconnectLogic] = []
    peer = _Peer(holder, fail_opens={1, 2, 3})
    logic = _logic(peer, holder, Backoff(0.5, 0.5, jitter=0.0), reappeared=lambda: True)
    await logic.start()
    try:
        await asyncio.sleep(0.3)
        assert peer.attempts == 1
    finally:
        await logic.stop()


@given(st.lists(st.integers(min_value=0, max_value=3_000_000_000), max_size=60), st.integers(0, 4_000_000_000))
def test_rate_window_counts_the_events_of_the_last_second(offsets_ns: list[int], later_ns: int) -> None:
    times = sorted(offsets_ns)
    window = RateWindow()
    for t in times:
        window.note(t)
    now = (times[-1] if times else 0) + later_ns
    assert window.rate_hz(now) == sum(1 for t in times if now - t <= 1_000_000_000)
