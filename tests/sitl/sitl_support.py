"""What every SITL test needs before it can run: the user's own ArduCopter binary and a netns."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BINARY = os.environ.get("ARDUPILOT_SITL", "")


def sitl_skip_reason() -> str | None:
    """Why this machine cannot run a SITL test, or None if it can (docs/sitl.md)."""
    if not BINARY:
        return "ARDUPILOT_SITL is not set (point it at your own ArduCopter SITL binary; see docs/sitl.md)"
    if not (Path(BINARY).is_file() and os.access(BINARY, os.X_OK)):
        return f"ARDUPILOT_SITL={BINARY} is not an executable file"
    if shutil.which("unshare") is None:
        return "unshare(1) not found: SITL must run in its own network namespace"
    return None


def skip_without_sitl(extra_reason: str | None = None) -> pytest.MarkDecorator:
    """Skip the test where SITL cannot run here (or for ``extra_reason``, checked after that)."""
    reason = sitl_skip_reason() or extra_reason
    return pytest.mark.skipif(reason is not None, reason=reason or "")
