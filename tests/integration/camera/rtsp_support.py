"""A real RTSP server (gst-rtsp-server, tools/rtsp_server.py) on loopback for the camera tests;
they skip where Debian's ffmpeg, python3-gi or gir1.2-gst-rtsp-server-1.0 is missing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
SERVER = REPO / "tools" / "rtsp_server.py"
SYSTEM_PYTHON = "/usr/bin/python3"
# 1920x1080 H.264 at 30 fps, a keyframe a second; cached across runs (encoding takes ~10 s).
CLIP = Path(tempfile.gettempdir()) / "pbvs-companion-tests" / "rtsp-1080p30-20s-v1.mp4"
CLIP_SECONDS = 20.0


def _server_missing() -> str | None:
    if shutil.which("ffmpeg") is None:
        return "Debian's ffmpeg is not installed"
    if not os.path.exists(SYSTEM_PYTHON):
        return "no system python3"
    probe = (
        "import gi; gi.require_version('GstRtspServer', '1.0'); from gi.repository import GstRtspServer; "
        "from gi.repository import Gst; Gst.init(None); "
        "assert all(Gst.ElementFactory.find(e) for e in ('qtdemux', 'h264parse', 'rtph264pay'))"
    )
    if subprocess.run([SYSTEM_PYTHON, "-c", probe], check=False, capture_output=True, timeout=30).returncode != 0:
        return "gst-rtsp-server (python3-gi, gir1.2-gst-rtsp-server-1.0, gstreamer1.0-plugins-good/bad) is missing"
    return None


def clip() -> Path:
    missing = _server_missing()
    if missing is not None:
        pytest.skip(missing)
    CLIP.parent.mkdir(parents=True, exist_ok=True)
    return _tool().encode_clip(CLIP, seconds=CLIP_SECONDS)


def server(clip_path: Path) -> Any:
    """tools/rtsp_server.py's ServerProcess serving ``clip_path`` (start it, kill it, start again)."""
    return _tool().ServerProcess(clip_path, python=SYSTEM_PYTHON)


def _tool() -> Any:
    sys.path.insert(0, str(SERVER.parent))
    try:
        import rtsp_server
    finally:
        sys.path.remove(str(SERVER.parent))
    return rtsp_server
