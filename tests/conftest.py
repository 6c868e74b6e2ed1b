"""Suite-wide fixtures: every async test fails if it leaves a task running.

Under CI (``CI`` set, as `.ci/run` does) hypothesis draws its examples from a fixed seed, so a run
is repeatable; locally it explores randomly and keeps what it finds in `.hypothesis/`.
"""

from __future__ import annotations

import asyncio
import inspect
import os

import pytest
from hypothesis import settings

# The shared helpers assert too: show their failing values as a test's own asserts would.
pytest.register_assert_rewrite("faults_support", "sitl_support")

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


# A SITL flight takes minutes (tools/sitl/fly_e2e.py: about 4 per mode): the 300 s guard of
# pyproject.toml is for a hung test, not for those.
SITL_TIMEOUT_S = 1800


# Beside the real-time group a unit test runs niced, so it takes only the CPU the real-time test on
# the other worker leaves (their rates and latencies are judged against the wall clock). Only where
# the niceness can be lowered again (root): a worker that ran a unit test may get the group next.
_NICE_UNIT = 10
_CAN_RENICE = hasattr(os, "setpriority") and hasattr(os, "geteuid") and os.geteuid() == 0


def pytest_runtest_setup(item: pytest.Item) -> None:
    if not (_CAN_RENICE and os.environ.get("PYTEST_XDIST_WORKER")):
        return
    realtime = item.get_closest_marker("xdist_group") is not None
    os.setpriority(os.PRIO_PROCESS, 0, 0 if realtime else _NICE_UNIT)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("virtual_clock") is not None:
            # A whole simulation on the virtual clock (sim/clock.py): its time skips the idle waits
            # and its judgements are in simulated time, so it may run beside the real-time group;
            # never two at once, for each is a daemon, an emulator and a render worker.
            item.add_marker(pytest.mark.xdist_group("virtual_clock"))
        elif "integration" in item.path.parts or "sitl" in item.path.parts:
            # Real time (ptys, sockets, emulators, a renderer process): never two at once.
            item.add_marker(pytest.mark.xdist_group("realtime"))
        if item.get_closest_marker("sitl") is not None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SITL_TIMEOUT_S))
        func = getattr(item, "function", None)
        if func is not None and inspect.iscoroutinefunction(func):
            item.fixturenames.append("_fail_on_leaked_tasks")  # type: ignore[attr-defined]


@pytest.fixture
async def _fail_on_leaked_tasks():
    before = set(asyncio.all_tasks())
    yield
    # Give just-cancelled tasks a chance to finish unwinding before judging them.
    for _ in range(3):
        await asyncio.sleep(0)
    leaked = [t for t in asyncio.all_tasks() - before if not t.done() and t is not asyncio.current_task()]
    for task in leaked:
        task.cancel()
    if leaked:
        pytest.fail(f"test leaked {len(leaked)} task(s): {[t.get_name() for t in leaked]}")
