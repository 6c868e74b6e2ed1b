"""What every SITL test needs before it can run: the user's own ArduCopter (or PX4 SIH) binary and a netns."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BINARY = os.environ.get("ARDUPILOT_SITL", "")
PX4_BINARY = os.environ.get("PX4_SITL", "")


def sitl_skip_reason(variable: str = "ARDUPILOT_SITL", what: str = "ArduCopter SITL binary") -> str | None:
    """Why this machine cannot run a SITL test, or None if it can (docs/sitl.md)."""
    binary = os.environ.get(variable, "")
    if not binary:
        return f"{variable} is not set (point it at your own {what}; see docs/sitl.md)"
    if not (Path(binary).is_file() and os.access(binary, os.X_OK)):
        return f"{variable}={binary} is not an executable file"
    if shutil.which("unshare") is None:
        return "unshare(1) not found: SITL must run in its own network namespace"
    return None


def skip_without_sitl(extra_reason: str | None = None, *, px4: bool = False) -> pytest.MarkDecorator:
    """Skip the test where SITL (PX4's with ``px4``) cannot run here (or for ``extra_reason``, checked after)."""
    reason = (
        sitl_skip_reason("PX4_SITL", "PX4 px4_sitl_sihlocal build's bin/px4") if px4 else sitl_skip_reason()
    ) or extra_reason
    return pytest.mark.skipif(reason is not None, reason=reason or "")
