"""While the daemon runs, a thread running Python holds the event loop off the GIL for at most
1 ms, not CPython's default 5 ms (the IMU latency's target; daemon/app.py, docs/performance.md)."""

from __future__ import annotations

import asyncio
import sys

import pytest

from pbvs_companion.daemon import app


@pytest.mark.parametrize("before_s", [0.005, 0.0002])
def test_the_switch_interval_is_lowered_while_running_and_restored(daemon_without_devices, before_s):
    daemon = daemon_without_devices()
    saved = sys.getswitchinterval()
    sys.setswitchinterval(before_s)
    try:

        async def main() -> float:
            await daemon.start()
            running = sys.getswitchinterval()
            await daemon.stop()
            return running

        running_s = asyncio.run(main())
        after_s = sys.getswitchinterval()
    finally:
        sys.setswitchinterval(saved)
    # Lowered to the daemon's bound, never raised above an embedding program's own setting.
    assert running_s == pytest.approx(min(before_s, app._GIL_SWITCH_INTERVAL_S), abs=1e-6)  # kept in us
    assert running_s <= 0.001 + 1e-9
    assert after_s == pytest.approx(before_s, abs=1e-6)
