"""The GCS's video (``[ui.video]``): the annotated view as RTP/H.264 on loopback, decoded by ffmpeg
as a ground station would; and a machine without ffmpeg told so in one line by check-config."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pbvs_companion.config.ui import VideoConfig
from pbvs_companion.daemon.frames import Frame
from pbvs_companion.daemon.operator import Overlay
from pbvs_companion.messages import Detection
from pbvs_companion.sim.user_config import replace_in_section
from pbvs_companion.ui.video import GcsVideo, encoder_problem

REPO = Path(__file__).resolve().parents[3]
CAMERA_PX = (640, 360)
WIDTH_PX = 320
pytestmark = pytest.mark.skipif(encoder_problem() is not None, reason=encoder_problem() or "")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _item():
    gray = np.full(CAMERA_PX[::-1], 100, dtype=np.uint8)
    corners = ((220.0, 100.0), (420.0, 100.0), (420.0, 260.0), (220.0, 260.0))
    detection = Detection(0, (320.0, 180.0), corners, 7, 1.0, "aruco")
    overlay = Overlay("TRACK", True, True, 0.8, (4.0, 0.0, 0.0, 1.0))  # 2-sigma 4 m north, 2 m east
    return (Frame(seq=1, t_exposure_ns=0, t_arrival_ns=0, gray=gray), detection, None, overlay)


def _decode(sdp: Path, size: tuple[int, int], frames: int) -> np.ndarray:
    out = subprocess.run(
        ["ffmpeg", "-hide_banner", "-loglevel", "error", "-protocol_whitelist", "file,udp,rtp",
         "-i", str(sdp), "-frames:v", str(frames), "-f", "rawvideo", "-pix_fmt", "bgr24", "pipe:1"],
        capture_output=True, timeout=20.0, check=False,
    )  # fmt: skip
    width, height = size
    n = len(out.stdout) // (width * height * 3)
    assert n >= 1, out.stderr.decode(errors="replace")[-500:]
    return np.frombuffer(out.stdout[: n * width * height * 3], np.uint8).reshape(n, height, width, 3)


def test_the_annotated_view_arrives_as_rtp_h264_with_its_box_state_and_ellipse(tmp_path):
    sdp = tmp_path / "stream.sdp"
    cfg = VideoConfig(enabled=True, host="127.0.0.1", port=_free_udp_port(), fps=10.0, width_px=WIDTH_PX)
    video = GcsVideo(cfg, CAMERA_PX, sdp_file=sdp)
    video.offer(_item())
    video.start()
    try:
        deadline = time.monotonic() + 10.0
        while not (sdp.exists() and "H264" in sdp.read_text()):
            assert time.monotonic() < deadline, "ffmpeg wrote no SDP"
            time.sleep(0.05)
        frames = _decode(sdp, video.size_px, 3)
    finally:
        video.stop()
    image = frames[-1].astype(int)
    assert image.shape == (180, 320, 3)
    b, g, r = image[..., 0], image[..., 1], image[..., 2]
    # The plain gray frame has no colour: the green box (0, 220, 0) and the orange ellipse
    # (0, 140, 255) are the annotation, through H.264's 4:2:0 chroma.
    green = (g > r + 60) & (g > b + 60)
    assert green[45:135, 105:215].sum() > 100  # the box, 110..210 x 50..130 at half scale
    orange = (r > g + 40) & (r > b + 100)
    assert orange[:, 240:].sum() > 30  # the ellipse in the top-right inset
    assert orange[:, :240].sum() < 10
    # The state line: white text on a black strip at the top left.
    strip = image[2:18, 2:100].mean(axis=2)
    assert (strip < 40).mean() > 0.5
    assert (strip > 180).sum() > 20
    assert video.frames_sent >= 3
    assert len(video.cpu_ns) == video.frames_sent


# What a ground station assumes of the stream, with no SDP from the sender (QGC's "UDP h.264"):
# RTP payload 96, H.264 with its parameter sets in the stream.
GCS_SDP = """v=0
o=- 0 0 IN IP4 127.0.0.1
s=pbvs
c=IN IP4 127.0.0.1
t=0 0
m=video {port} RTP/AVP 96
a=rtpmap:96 H264/90000
a=fmtp:96 packetization-mode=1
"""


def _user_config(tmp_path: Path, port: int) -> Path:
    """The shipped config/pbvs.toml with a video file as the camera, no FC, no page, and the
    GCS's video on, as docs/operator.md tells a user."""
    import cv2

    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1920, 1080))
    rng = np.random.default_rng(1)
    for _ in range(10):
        writer.write(rng.integers(60, 90, (1080, 1920, 3), dtype=np.uint8))
    writer.release()
    text = (REPO / "config/pbvs.toml").read_text()
    for old, new in (
        ('source = "0"', f'source = "{video}"'),
        ('endpoint = "serial:/dev/ttyAMA0:921600"', f'endpoint = "udpin:127.0.0.1:{_free_udp_port()}"'),
        ('status_file = "/run/pbvs-companion/status.json"', f'status_file = "{tmp_path / "status.json"}"'),
        ('record_dir = "/var/lib/pbvs-companion/records"', f'record_dir = "{tmp_path / "records"}"'),
        ('listen = "127.0.0.1:8080"', 'listen = ""'),
        ("port = 5600", f"port = {port}"),
    ):
        assert old in text, f"config/pbvs.toml no longer has {old!r}"
        text = text.replace(old, new, 1)
    text = replace_in_section(text, "ui.video", "enabled = false", "enabled = true")
    config = tmp_path / "pbvs.toml"
    config.write_text(text)
    return config


def test_the_daemon_run_as_the_user_runs_it_streams_what_a_gcs_decodes_without_an_sdp(tmp_path):
    port = _free_udp_port()
    config = _user_config(tmp_path, port)
    sdp = tmp_path / "gcs.sdp"
    sdp.write_text(GCS_SDP.format(port=port))
    with (tmp_path / "daemon.log").open("w") as log:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "pbvs_companion", "run", "--config", str(config)],
            stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        frames = _decode(sdp, (640, 360), 2)  # the GCS opens while the daemon starts: a key frame a second
    finally:
        daemon.terminate()
        daemon.wait(20.0)
    log_text = (tmp_path / "daemon.log").read_text()
    assert "GCS video: RTP/H.264 640x360 at 10 fps" in log_text, log_text[-2000:]
    image = frames[-1].astype(int).mean(axis=2)
    strip = image[2:18, 2:120]  # the state line: white text on black
    assert (strip < 40).mean() > 0.5, log_text[-2000:]
    assert (strip > 180).sum() > 20, log_text[-2000:]
    assert 50 < image[100:300, 100:500].mean() < 110  # the camera's frame (gray 60-90) below it
    assert "Traceback" not in log_text


def test_check_config_says_in_one_line_when_ffmpeg_is_missing(tmp_path):
    text = (REPO / "config/pbvs.toml").read_text()
    assert "[ui.video]\n" in text
    config = tmp_path / "pbvs.toml"
    config.write_text(replace_in_section(text, "ui.video", "enabled = false", "enabled = true"))
    bin_dir = tmp_path / "bin"  # a PATH without ffmpeg
    bin_dir.mkdir()
    env = {**os.environ, "PATH": str(bin_dir)}
    proc = subprocess.run(
        [sys.executable, "-m", "pbvs_companion", "check-config", str(config)],
        capture_output=True, text=True, env=env, timeout=60.0, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "ui.video" in ln]
    assert lines == ["warning: ui.video.enabled: ffmpeg is not installed (Debian: apt-get install ffmpeg): "
                     "the daemon sends no video"], proc.stderr  # fmt: skip
    assert proc.stdout.strip() == "ok"


def test_an_encoder_that_dies_is_started_again_and_a_bad_frame_costs_only_itself(tmp_path, caplog):
    cfg = VideoConfig(enabled=True, host="127.0.0.1", port=_free_udp_port(), fps=10.0, width_px=WIDTH_PX)
    video = GcsVideo(cfg, CAMERA_PX)
    video.offer(_item())
    video.start()
    try:
        deadline = time.monotonic() + 10.0
        while video.frames_sent < 3:
            assert time.monotonic() < deadline, "no frame sent"
            time.sleep(0.05)
        first = video._proc
        assert first is not None
        first.kill()
        while video.restarts < 1 or video._proc is first or video._proc is None:
            assert time.monotonic() < deadline + 5.0, "ffmpeg not started again"
            time.sleep(0.05)
        sent = video.frames_sent
        video.offer((None, None, None, None))  # a frame the drawing cannot take
        time.sleep(0.3)
        video.offer(_item())
        while video.frames_sent < sent + 3:
            assert time.monotonic() < deadline + 10.0, "no frame after the restart"
            time.sleep(0.05)
    finally:
        video.stop()
    assert video._thread is not None
    assert not video._thread.is_alive()
    assert "ffmpeg exited" in caplog.text
    assert "cannot draw frame" in caplog.text
