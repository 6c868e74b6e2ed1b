#!/usr/bin/env python3
"""What the GCS's video (``[ui.video]``) costs (docs/operator.md, "Measured"):

    .venv/bin/python tools/video_bench.py [--seconds 20] [--fps 10] [--width 640] [--camera 1920x1080]
    .venv/bin/python tools/video_bench.py --daemon [--seconds 20]

A stand-in for the daemon's loop offers a new camera-sized frame (with a detection and the
overlay) at ``--camera-fps`` to :class:`~pbvs_companion.ui.video.GcsVideo`, which sends RTP/H.264
to a loopback port nobody reads (UDP: the send costs the same). Measured: the stream thread's CPU
per frame sent (drawing, scaling, the pipe write) and its wall time, the offer's cost on the
loop, the daemon process's CPU added (the thread's CPU over the run), and ffmpeg's own CPU (a
separate process; on the same board it takes a core's share too).

``--daemon``: ``pbvs-companion run`` itself (the shipped config, a 1920x1080 30 fps video file as
the camera, no FC, no page), twice, ``[ui.video]`` off then on: the daemon process's CPU over
``--seconds`` after a warm-up, each time, and ffmpeg's. Prints one JSON object; quote ``uptime``
with it (this shared 2-core VM).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    """The children of every thread of ``pid`` (ffmpeg is the stream thread's)."""
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return kids


def _daemon_run(config_text: str, workdir: Path, seconds: float) -> dict:
    import subprocess

    config = workdir / "pbvs.toml"
    config.write_text(config_text)
    status = workdir / "status.json"

    def frames() -> int:
        try:
            return int(json.loads(status.read_text())["counters"]["frames"])
        except (OSError, ValueError, KeyError):
            return 0

    with (workdir / "daemon.log").open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "pbvs_companion", "run", "--config", str(config)],
            stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        time.sleep(8.0)  # start-up, the camera opened, the encoder started
        kids = _children(proc.pid)
        t0, c0, k0, f0 = time.monotonic(), _proc_cpu_s(proc.pid), sum(_proc_cpu_s(k) for k in kids), frames()
        time.sleep(seconds)
        t1, c1, k1, f1 = time.monotonic(), _proc_cpu_s(proc.pid), sum(_proc_cpu_s(k) for k in kids), frames()
    finally:
        proc.terminate()
        proc.wait(20.0)
    # A starved daemon skips camera frames (camera.process_every_n's automatic skip): its CPU
    # follows the frames it had time for, so each run says how many it processed.
    return {
        "daemon_cpu_pct_of_core": round(100.0 * (c1 - c0) / (t1 - t0), 1),
        "camera_frames_processed_per_s": round((f1 - f0) / (t1 - t0), 1),
        "daemon_cpu_ms_per_camera_frame": round(1e3 * (c1 - c0) / max(1, f1 - f0), 2),
        "ffmpeg_cpu_pct_of_core": round(100.0 * (k1 - k0) / (t1 - t0), 1),
        "encoders": len(kids),
    }


def daemon_main(seconds: float) -> int:
    """``pbvs-companion run`` with ``[ui.video]`` off, then on: the daemon's CPU each time."""
    import tempfile

    import cv2
    import numpy as np

    from pbvs_companion.sim.user_config import replace_in_section

    repo = Path(__file__).resolve().parents[1]
    workdir = Path(tempfile.mkdtemp(prefix="pbvs-video-bench-"))
    video = workdir / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1920, 1080))
    rng = np.random.default_rng(1)
    for _ in range(30):
        writer.write(rng.integers(40, 200, (1080, 1920, 3), dtype=np.uint8))
    writer.release()
    text = (repo / "config/pbvs.toml").read_text()
    for old, new in (
        ('source = "0"', f'source = "{video}"'),
        ('endpoint = "serial:/dev/ttyAMA0:921600"', 'endpoint = "udpin:127.0.0.1:14999"'),
        ('status_file = "/run/pbvs-companion/status.json"', f'status_file = "{workdir / "status.json"}"'),
        ('record_dir = "/var/lib/pbvs-companion/records"', f'record_dir = "{workdir / "records"}"'),
        ('listen = "127.0.0.1:8080"', 'listen = ""'),
        ("port = 5600", "port = 45601"),
    ):
        text = text.replace(old, new, 1)
    off = _daemon_run(text, workdir, seconds)
    on = _daemon_run(replace_in_section(text, "ui.video", "enabled = false", "enabled = true"), workdir, seconds)
    result = {
        "video_off": off,
        "video_on": on,
        "daemon_cpu_added_pct_of_core": round(on["daemon_cpu_pct_of_core"] - off["daemon_cpu_pct_of_core"], 1),
        "seconds_each": seconds,
        "loadavg": os.getloadavg(),
    }
    print(json.dumps(result))
    return 0


def main() -> int:
    import numpy as np

    from pbvs_companion.config.ui import VideoConfig
    from pbvs_companion.daemon.frames import Frame
    from pbvs_companion.daemon.operator import Overlay
    from pbvs_companion.messages import Detection
    from pbvs_companion.ui.video import GcsVideo, encoder_problem

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--bitrate-kbps", type=int, default=1000)
    parser.add_argument("--camera", default="1920x1080")
    parser.add_argument("--camera-fps", type=float, default=30.0)
    parser.add_argument("--daemon", action="store_true", help="measure `pbvs-companion run` itself, video off and on")
    args = parser.parse_args()
    if args.daemon:
        return daemon_main(args.seconds)
    problem = encoder_problem()
    if problem is not None:
        print(problem, file=sys.stderr)
        return 2
    cam_w, cam_h = (int(v) for v in args.camera.split("x"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = VideoConfig(enabled=True, port=port, fps=args.fps, width_px=args.width, bitrate_kbps=args.bitrate_kbps)
    video = GcsVideo(cfg, (cam_w, cam_h))
    rng = np.random.default_rng(1)
    # A textured scene (H.264 has real work to do) and a landmark box that moves.
    base = rng.integers(40, 200, (cam_h, cam_w), dtype=np.uint8)
    overlay = Overlay("TRACK", True, True, 0.8, (0.16, 0.02, 0.02, 0.09))
    offers_ns: list[int] = []
    video.start()
    cpu0 = None
    t_end = time.monotonic() + args.seconds
    seq = 0
    warm_until = time.monotonic() + 2.0  # ffmpeg's start-up is not the steady state
    while time.monotonic() < t_end:
        seq += 1
        shift = seq % 200
        gray = np.roll(base, shift, axis=1)
        u = cam_w * 0.3 + 3 * shift
        corners = ((u, cam_h * 0.4), (u + 200, cam_h * 0.4), (u + 200, cam_h * 0.6), (u, cam_h * 0.6))
        det = Detection(seq, (u + 100, cam_h * 0.5), corners, 7, 1.0, "aruco")
        t0 = time.perf_counter_ns()
        video.offer((Frame(seq, seq, seq, gray), det, None, overlay))
        offers_ns.append(time.perf_counter_ns() - t0)
        if cpu0 is None and time.monotonic() >= warm_until:
            cpu0 = (time.monotonic(), sum(video.cpu_ns), len(video.cpu_ns), _proc_cpu_s(video._proc.pid))
        time.sleep(1.0 / args.camera_fps)
    assert cpu0 is not None
    assert video._proc is not None
    t1, thread_cpu1, n1, ff1 = time.monotonic(), sum(video.cpu_ns), len(video.cpu_ns), _proc_cpu_s(video._proc.pid)
    video.stop()
    span = t1 - cpu0[0]
    per_frame_cpu = [ns / 1e6 for ns in list(video.cpu_ns)[cpu0[2] :]]
    per_frame_wall = [ns / 1e6 for ns in list(video.wall_ns)[cpu0[2] :]]
    result = {
        "stream": f"{video.size_px[0]}x{video.size_px[1]} at {args.fps:g} fps, {args.bitrate_kbps} kbit/s",
        "camera": f"{cam_w}x{cam_h} at {args.camera_fps:g} fps offered",
        "seconds_measured": round(span, 1),
        "frames_sent": n1 - cpu0[2],
        "frames_repeated": video.frames_repeated,
        "sent_fps": round((n1 - cpu0[2]) / span, 2),
        "thread_cpu_ms_per_frame_p50": round(_pct(per_frame_cpu, 0.5), 2),
        "thread_cpu_ms_per_frame_p99": round(_pct(per_frame_cpu, 0.99), 2),
        "thread_wall_ms_per_frame_p50": round(_pct(per_frame_wall, 0.5), 2),
        "thread_wall_ms_per_frame_p99": round(_pct(per_frame_wall, 0.99), 2),
        "offer_us_p50": round(_pct(offers_ns, 0.5) / 1e3, 2),
        "offer_us_p99": round(_pct(offers_ns, 0.99) / 1e3, 2),
        "daemon_cpu_added_pct_of_core": round(100.0 * (thread_cpu1 - cpu0[1]) / 1e9 / span, 2),
        "ffmpeg_cpu_pct_of_core": round(100.0 * (ff1 - cpu0[3]) / span, 1),
        "restarts": video.restarts,
        "loadavg": os.getloadavg(),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
