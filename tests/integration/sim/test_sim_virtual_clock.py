"""The virtual-time loop: idle waits are skipped, real pty I/O still flows, executor work is timed."""

from __future__ import annotations

import asyncio
import os
import threading
import time
import tty

from pbvs_companion import clock
from pbvs_companion.sim.clock import VirtualClock, VirtualTimeEventLoop, run


def test_200hz_over_a_real_pty_runs_faster_than_real_time_without_loss():
    async def main():
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        loop = asyncio.get_running_loop()
        received: list[tuple[int, int, int, int]] = []
        sent_real_ns: list[int] = []
        buffer = bytearray()

        def on_readable():
            buffer.extend(os.read(slave, 65536))
            while len(buffer) >= 8:
                sent_ns = int.from_bytes(buffer[:8], "little")
                del buffer[:8]
                received.append((sent_ns, clock.monotonic_ns(), sent_real_ns.pop(0), time.monotonic_ns()))

        loop.add_reader(slave, on_readable)
        start = loop.time()
        try:
            for k in range(2000):  # 10 s at 200 Hz
                await asyncio.sleep(max(0.0, start + (k + 1) * 0.005 - loop.time()))
                sent_real_ns.append(time.monotonic_ns())
                os.write(master, clock.monotonic_ns().to_bytes(8, "little"))
                clock.note_pty_write()  # what the emulator and the gimbal link do after a write
            await asyncio.sleep(0.05)
        finally:
            loop.remove_reader(slave)
            os.close(master)
            os.close(slave)
        return received, loop.time() - start

    wall0 = time.monotonic()
    received, sim_elapsed = run(main())
    wall = time.monotonic() - wall0
    assert len(received) == 2000
    assert sim_elapsed >= 10.0
    assert wall < sim_elapsed / 2  # the idle waits were skipped
    delays_ns = sorted(arrived - sent for sent, arrived, _, _ in received)
    assert delays_ns[len(delays_ns) // 2] < 1_000_000
    # On a loaded machine some bytes arrive milliseconds late in wall time too (the process or the
    # kernel's pty worker was not scheduled); that lateness is real and counts as simulated time.
    # What the clock controls is the part it skipped while the bytes were in flight: the grace
    # wait keeps that near zero.
    skipped_ns = sorted(
        (arrived - sent) - (arrived_real - sent_real) for sent, arrived, sent_real, arrived_real in received
    )
    assert skipped_ns[int(len(skipped_ns) * 0.98)] < 1_000_000


def _compute_for(seconds: float) -> None:
    """Work (this thread's CPU time) for ``seconds``, however long the host takes to give it."""
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_executor_work_is_not_skipped():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await loop.run_in_executor(None, _compute_for, 0.05)
        return loop.time() - t0

    elapsed = run(main())
    assert 0.04 <= elapsed < 0.5


def test_time_the_host_takes_from_the_process_is_not_simulated_time():
    # A process the host does not run (here: asleep, as one preempted by other jobs) does not age;
    # its own computing does, at the wall's rate at most (a busy host must not slow the daemon).
    vclock = VirtualClock()
    t0 = vclock.monotonic_ns()
    time.sleep(0.1)
    t1 = vclock.monotonic_ns()
    wall0 = time.monotonic_ns()
    _compute_for(0.05)
    t2, wall = vclock.monotonic_ns(), time.monotonic_ns() - wall0
    assert t1 - t0 < 10_000_000
    assert 45_000_000 <= t2 - t1 <= wall + 1_000_000


def test_realtime_mode_never_skips():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await asyncio.sleep(0.1)
        return loop.time() - t0, loop.virtual_clock.offset_ns

    elapsed, offset_ns = run(main(), realtime=True)
    assert elapsed >= 0.1
    assert offset_ns == 0


def test_clock_is_installed_only_while_the_loop_lives():
    loop = VirtualTimeEventLoop(VirtualClock())
    try:
        loop.run_until_complete(asyncio.sleep(5.0))
        assert clock.monotonic_ns() - time.monotonic_ns() >= 4_000_000_000
    finally:
        loop.close()
    assert abs(clock.monotonic_ns() - time.monotonic_ns()) < 100_000_000


def test_a_job_due_later_lets_time_skip_up_to_when_it_is_due_and_holds_it_there():
    """The render process's contract: the world computing ahead costs no simulated time; at the
    instant its result is due the clock waits for it, held, and skips again once it is done."""

    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        job: asyncio.Future[None] = loop.create_future()
        due_ns = int((t0 + 0.5) * 1e9)
        loop.track_external_job(job, due_ns)
        # A thread finishes the job after 0.3 s of real time (counted from before its start, so
        # that a pause of this thread between the two cannot make the job look early).
        wall0 = time.monotonic()
        threading.Timer(0.3, lambda: loop.call_soon_threadsafe(job.set_result, None)).start()
        await asyncio.sleep(0.2)  # before the job is due: skipped
        before_due = (loop.time() - t0, time.monotonic() - wall0)
        await job
        done = (loop.time() - t0, time.monotonic() - wall0)
        await asyncio.sleep(5.0)  # nothing out any more: skipped
        after = (loop.time() - t0, time.monotonic() - wall0)
        return before_due, done, after

    before_due, done, after = run(main())
    assert before_due[0] >= 0.2
    assert before_due[1] < 0.15
    # Done after 0.3 s of real time, at the simulated instant it was due (give or take the
    # callbacks that ran on the way).
    assert done[1] >= 0.29
    assert 0.5 <= done[0] < 0.52
    assert after[0] >= 5.5
    assert after[1] < done[1] + 0.5


def test_a_job_without_a_due_time_stops_all_skipping():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        job: asyncio.Future[None] = loop.create_future()
        loop.track_external_job(job)
        loop.call_later(0.1, job.set_result, None)
        await job
        return loop.time() - t0

    elapsed = run(main())
    assert 0.09 <= elapsed < 0.5
