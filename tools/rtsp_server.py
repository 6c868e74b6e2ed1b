#!/usr/bin/env python3
"""A real RTSP server on loopback for the camera tests and benchmarks: gst-rtsp-server (Debian's
``gir1.2-gst-rtsp-server-1.0``) serving an H.264 MP4 file in real time, as a camera streams.

Run with the system Python (it needs ``python3-gi``, which the venv does not have):

    /usr/bin/python3 tools/rtsp_server.py CLIP.mp4 --port 8554 --path /main.264

``encode_clip`` makes the file with Debian's ``ffmpeg`` (1920x1080, 30 fps, a keyframe a second,
like a SIYI camera's stream). Prints ``ready rtsp://127.0.0.1:PORT/PATH`` once it listens.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path


def encode_clip(
    path: Path, *, seconds: float = 40.0, width_px: int = 1920, height_px: int = 1080, fps: int = 30
) -> Path:
    """Encode a test-pattern H.264 clip with ffmpeg unless ``path`` exists; returns ``path``."""
    if path.exists():
        return path
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RuntimeError("ffmpeg is not installed (Debian: apt-get install ffmpeg)")
    tmp = path.with_name(path.name + ".part.mp4")
    cmd = [
        ffmpeg, "-loglevel", "error", "-y", "-f", "lavfi",
        "-i", f"testsrc2=size={width_px}x{height_px}:rate={fps}:duration={seconds}",
        "-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-pix_fmt", "yuv420p",
        "-g", str(fps), "-bf", "0", "-b:v", "4M", str(tmp),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, timeout=600)
    tmp.rename(path)
    return path


class ServerProcess:
    """This server as a child process (system Python); ``start()`` again after ``kill()`` serves
    on the same port, as a camera that rebooted."""

    def __init__(self, clip: Path, port: int = 0, python: str = "/usr/bin/python3") -> None:
        self.clip = clip
        self.port = port
        self.url = ""
        self._python = python
        self._proc: subprocess.Popen[str] | None = None

    def start(self) -> str:
        self._proc = subprocess.Popen(
            [self._python, str(Path(__file__).resolve()), str(self.clip), "--port", str(self.port)],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        assert self._proc.stdout is not None
        line = self._proc.stdout.readline().strip()
        if not line.startswith("ready "):
            self.kill()
            raise RuntimeError(f"the RTSP server did not start: {line!r}")
        self.url = line.split(" ", 1)[1]
        self.port = int(self.url.split(":")[2].split("/")[0])
        return self.url

    def kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.wait(timeout=10)


def serve(clip: Path, port: int, mount: str) -> None:
    import gi

    gi.require_version("Gst", "1.0")
    gi.require_version("GstRtspServer", "1.0")
    from gi.repository import GLib, Gst, GstRtspServer

    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(str(port))
    factory = GstRtspServer.RTSPMediaFactory()
    # Each client gets the clip from its start, in real time (the server's sinks sync to the clock).
    factory.set_launch(
        f'( filesrc location="{clip}" ! qtdemux ! h264parse ! rtph264pay name=pay0 pt=96 config-interval=-1 )'
    )
    factory.set_shared(False)
    server.get_mount_points().add_factory(mount, factory)
    if server.attach(None) == 0:
        raise SystemExit(f"cannot listen on 127.0.0.1:{port}")
    print(f"ready rtsp://127.0.0.1:{server.get_bound_port()}{mount}", flush=True)
    GLib.MainLoop().run()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clip", type=Path)
    parser.add_argument("--port", type=int, default=8554)
    parser.add_argument("--path", default="/main.264")
    parser.add_argument("--encode", action="store_true", help="encode the clip first if it is missing")
    args = parser.parse_args()
    if args.encode:
        encode_clip(args.clip)
    if not args.clip.is_file():
        sys.exit(f"{args.clip}: no such file")
    serve(args.clip.resolve(), args.port, args.path)


if __name__ == "__main__":
    main()
