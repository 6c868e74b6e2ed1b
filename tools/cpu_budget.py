#!/usr/bin/env python3
"""The whole daemon's CPU budget per frame: ``pbvs-companion run`` on rendered 1080p30 videos.

    .venv/bin/python tools/cpu_budget.py                       # H.264 and MJPEG, SEARCH and TRACK
    .venv/bin/python tools/cpu_budget.py --codec h264 --scene track --seconds 10
    .venv/bin/python tools/cpu_budget.py --set camera.process_every_n=2   # a rung of the ladder

Each run starts ``pbvs-companion gimbal-emulator --pty`` and ``pbvs-companion fc-peer`` in their
own processes, then ``pbvs-companion run`` with the shipped config/pbvs.toml (or ``--config``)
pointed at them, its camera.source a rendered video (the ArUco landmark of the shipped config
near the image centre: TRACK; the same ground without it: SEARCH), and ``$PBVS_STAGE_PROFILE``
set so that the daemon records each stage's thread CPU (pbvs_companion/daemon/stages.py). After
``--warmup`` seconds it measures ``--seconds``: the process's and each thread's CPU from /proc,
each frame's stages (decode, colour, predict, detect, estimation) with p50/p99, the IMU samples'
handling latency (handled minus the sample's clock-synced time), the frame rate reached, the
frames skipped and dropped. Prints a short table and, last, one JSON line (``--json FILE`` also
writes it). A benchmark, never a test: quote the load average it prints (docs/performance.md).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_CONFIG = ROOT / "config" / "pbvs.toml"
FRAME_RATE_HZ = 30.0
HEIGHT_M = 10.0  # the camera above the landmark
CLK_TCK = os.sysconf("SC_CLK_TCK")
H264_BITRATE = "6M"  # a 1080p30 camera stream's, 4-8 Mbit/s
STAGES = ("decode", "colour", "predict", "detect", "estimation")


# --- the videos --------------------------------------------------------------------------------


def render_clip(path: Path, *, codec: str, landmark: bool, seconds: float) -> Path:
    """A 1920x1080 30 fps clip looking down at the shipped config's marker (id 7, 1 m) from 10 m,
    the gimbal wobbling by a degree, with sensor noise; encoded by ffmpeg (H.264) or OpenCV (MJPEG)."""
    import cv2

    from pbvs_companion.model.rotation import camera_to_ned
    from pbvs_companion.sim.render import PAPER_CAMERA, ArucoLandmark, Scene, render_frame

    if path.exists():
        return path
    scene = Scene(landmarks=(ArucoLandmark(marker_id=7, side_m=1.0, yaw_rad=0.3),) if landmark else (), ground_seed=3)
    rng = np.random.default_rng(1)
    w, h = PAPER_CAMERA.width_px, PAPER_CAMERA.height_px
    tmp = path.with_name(path.stem + ".part" + path.suffix)
    if codec == "h264":
        encoder = subprocess.Popen(
            [
                *("ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "gray", "-s", f"{w}x{h}"),
                *("-r", str(FRAME_RATE_HZ), "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-g", "30"),
                # At a gimbal camera's bitrate: left to its quality target, x264 drops the noise
                # and makes a 0.7 Mbit/s clip that decodes in a tenth of the time.
                *("-b:v", H264_BITRATE, "-maxrate", H264_BITRATE, "-bufsize", "12M"),
                *("-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)),
            ],
            stdin=subprocess.PIPE,
        )
        assert encoder.stdin is not None
        write = encoder.stdin.write
    else:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), FRAME_RATE_HZ, (w, h), isColor=False)
        if not writer.isOpened():
            raise SystemExit("OpenCV cannot write MJPEG here")
        write = writer.write
    for k in range(round(seconds * FRAME_RATE_HZ)):
        t = k / FRAME_RATE_HZ
        wobble = math.radians(1.0)
        R_nc = camera_to_ned(
            wobble * math.sin(2 * math.pi * t / 1.7),
            math.radians(15.0) + wobble * math.sin(2 * math.pi * t / 2.3),
            wobble * math.sin(2 * math.pi * t / 3.1),
        )
        position = -HEIGHT_M / R_nc[2, 2] * R_nc[:, 2]  # the optical axis through the landmark
        frame = render_frame(scene, PAPER_CAMERA, R_nc, position, rng, noise_sigma=2.0)
        write(frame.gray.tobytes() if codec == "h264" else frame.gray)
    if codec == "h264":
        encoder.stdin.close()
        if encoder.wait() != 0:
            raise SystemExit("ffmpeg failed to encode the clip")
    else:
        writer.release()
    tmp.replace(path)
    return path


# --- the config --------------------------------------------------------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, dt.date):
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def to_toml(data: dict[str, Any], prefix: str = "") -> str:
    """The config's own shapes (tables, arrays of tables, scalars, lists) as TOML."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict) and _plain(v)]
    out = "\n".join(lines) + "\n"
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out += f"\n[{name}]\n" + to_toml(value, name + ".")
        elif isinstance(value, list) and not _plain(value):
            for item in value:
                out += f"\n[[{name}]]\n" + to_toml(item, name + ".")
    return out


def _plain(value: Any) -> bool:
    return not (isinstance(value, list) and value and isinstance(value[0], dict))


def parse_set(text: str) -> tuple[list[str], Any]:
    key, sep, raw = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: KEY=VALUE expected")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip().split("."), value


def write_config(base: Path, out: Path, overrides: dict[str, Any], sets: list[tuple[list[str], Any]]) -> Path:
    data = tomllib.loads(base.read_text(encoding="utf-8"))
    for dotted, value in [*((k.split("."), v) for k, v in overrides.items()), *sets]:
        table = data
        for part in dotted[:-1]:
            table = table.setdefault(part, {})
        table[dotted[-1]] = value
    out.write_text(to_toml(data), encoding="utf-8")
    return out


def half_size_keys(config: Path) -> list[tuple[list[str], Any]]:
    """The [camera] keys of the 960x540 rung: the size and intrinsics of ``config`` halved (a pixel
    centre at c maps to (c - 0.5) / 2 when 2x2 blocks are averaged)."""
    camera = tomllib.loads(config.read_text(encoding="utf-8"))["camera"]
    keys: dict[str, Any] = {
        "width_px": camera["width_px"] // 2,
        "height_px": camera["height_px"] // 2,
        "fx_px": camera["fx_px"] / 2,
        "fy_px": camera["fy_px"] / 2,
        "cx_px": (camera["cx_px"] - 0.5) / 2,
        "cy_px": (camera["cy_px"] - 0.5) / 2,
    }
    return [(["camera", key], value) for key, value in keys.items()]


# --- one run -----------------------------------------------------------------------------------


def _cli(*args: str, **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "pbvs_companion", *args], text=True, **kw)


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def thread_cpu_ticks(pid: int) -> dict[int, tuple[str, int]]:
    """Each of ``pid``'s threads: its kernel name (FFmpeg's decoder threads name themselves
    ``av:CODEC:...``) and its utime + stime in clock ticks (/proc/PID/task/TID)."""
    ticks = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        ticks[int(task.name)] = (comm, int(fields[11]) + int(fields[12]))
    return ticks


def thread_runqueue_ns(pid: int) -> dict[int, int]:
    """Each of ``pid``'s threads: how long it has waited runnable for a CPU (/proc/PID/task/TID/schedstat's
    second field): time the host gave to others, never the GIL's (a thread waiting for it sleeps)."""
    waits = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            waits[int(task.name)] = int((task / "schedstat").read_text().split()[1])
        except (OSError, IndexError, ValueError):
            continue
    return waits


def _wait_status(path: Path, want_mode: str | None, deadline: float) -> dict[str, Any]:
    status: dict[str, Any] = {}
    while time.monotonic() < deadline:
        try:
            status = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            status = {}
        if status.get("camera") == "up" and (want_mode is None or status.get("state") == want_mode):
            return status
        time.sleep(0.2)
    return status


def run_daemon(clip: Path, work: Path, args: argparse.Namespace, *, scene: str) -> dict[str, Any]:
    """The three processes, the warm-up and the measured window: the daemon's profile and /proc."""
    link = work / "gimbal-tty"
    emulator = _cli("gimbal-emulator", "--pty", "--link", str(link), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    peer = _cli(
        "fc-peer", "--listen", "udp:127.0.0.1:0", "--position", "26.05475,119.19800,20.0",
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    daemon = None
    try:
        assert emulator.stdout is not None
        assert peer.stdout is not None
        emulator.stdout.readline()
        port = int(peer.stdout.readline().strip().rsplit(":", 1)[1])
        status_path = work / "status.json"
        profile_path = work / "profile.json"
        config = write_config(
            args.config,
            work / "pbvs.toml",
            {
                "camera.source": str(clip),
                "gimbal.stm32.serial_url": str(link),
                "fc.endpoint": f"udpout:127.0.0.1:{port}",
                "daemon.status_file": str(status_path),
                "daemon.record_dir": str(work / "records"),
                "daemon.log_level": "WARNING",
            },
            args.set,
        )
        env = {**os.environ, "PBVS_STAGE_PROFILE": str(profile_path)}
        with open(work / "daemon.log", "w", encoding="utf-8") as log:
            daemon = _cli("run", "--config", str(config), env=env, stdout=log, stderr=log)
        status = _wait_status(status_path, "TRACK" if scene == "track" else None, time.monotonic() + 60.0)
        if daemon.poll() is not None or status.get("camera") != "up":
            raise SystemExit(f"the daemon did not come up: {status or (work / 'daemon.log').read_text()[-2000:]}")
        time.sleep(args.warmup)
        load_before = os.getloadavg()
        t0_ns, ticks0, waits0 = time.monotonic_ns(), thread_cpu_ticks(daemon.pid), thread_runqueue_ns(daemon.pid)
        time.sleep(args.seconds)
        t1_ns, ticks1, waits1 = time.monotonic_ns(), thread_cpu_ticks(daemon.pid), thread_runqueue_ns(daemon.pid)
        final_status = json.loads(status_path.read_text(encoding="utf-8"))
        load_after = os.getloadavg()
        _stop(daemon)
        profile = json.loads(profile_path.read_text(encoding="utf-8"))
    finally:
        for proc in (daemon, peer, emulator):
            if proc is not None:
                _stop(proc)
    return {
        "window_ns": (t0_ns, t1_ns),
        "ticks": (ticks0, ticks1),
        "runqueue": (waits0, waits1),
        "profile": profile,
        "status": final_status,
        "load": (load_before, load_after),
    }


# --- the figures -------------------------------------------------------------------------------


def _pct(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "mean": None}
    a = np.asarray(values)
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "mean": round(float(a.mean()), 3),
    }


def summarise(raw: dict[str, Any], mode: str, nominal_fps: float = FRAME_RATE_HZ) -> dict[str, Any]:
    """Per frame of ``mode`` processed in the window: each stage, their sums, the rest per frame;
    and the same with the per-second work shared over ``nominal_fps`` frames, as a host that keeps
    up with the camera would share it (``at_nominal_fps``)."""
    t0, t1 = raw["window_ns"]
    profile = raw["profile"]
    frames = {seq: m for seq, t, m in profile["modes"] if t0 <= t < t1}
    in_mode = {seq for seq, m in frames.items() if m == mode}
    stage_ms: dict[str, dict[int, float]] = {s: {} for s in STAGES}
    sampled_ns = 0  # every stage sample in the window, attributed to its frame or not
    skipped, skipped_ms = 0, 0.0
    for stage, seq, t, cpu in profile["frames"]:
        if not t0 <= t < t1:
            continue
        sampled_ns += cpu
        if stage == "skipped":
            skipped += 1
            skipped_ms += cpu / 1e6
        elif seq in frames:
            stage_ms[stage][seq] = stage_ms[stage].get(seq, 0.0) + cpu / 1e6
    imu = [(lat, cpu) for t, lat, cpu in profile["imu"] if t0 <= t < t1]
    periodic: dict[str, float] = {}
    for what, t, cpu in profile["periodic"]:
        if t0 <= t < t1:
            periodic[what] = periodic.get(what, 0.0) + cpu / 1e6
    n_frames = max(1, len(frames))
    seconds = (t1 - t0) / 1e9
    ticks0, ticks1 = raw["ticks"]
    names = {int(k): v for k, v in profile["threads"].items()}
    threads: dict[str, float] = {}
    for tid, (comm, end) in ticks1.items():
        name = _thread_group(names.get(tid), comm)
        start = ticks0.get(tid, (comm, 0))[1]
        threads[name] = threads.get(name, 0.0) + (end - start) * 1e3 / CLK_TCK
    waits0, waits1 = raw.get("runqueue", ({}, {}))
    runqueue: dict[str, float] = {}
    for tid, end in waits1.items():
        name = _thread_group(names.get(tid), ticks1.get(tid, ("", 0))[0])
        runqueue[name] = runqueue.get(name, 0.0) + (end - waits0.get(tid, 0)) / 1e6 / seconds
    process_ms = sum(threads.values())
    decoder_ms = sum(v for k, v in threads.items() if k.startswith("av:"))
    imu_cpu_ms = sum(cpu for _, cpu in imu) / 1e6
    # What no stage sample covers (links, servo, timers, status, recorder, OpenCV's pool), per frame.
    rest_ms = max(0.0, process_ms - decoder_ms - sampled_ns / 1e6 - imu_cpu_ms) / n_frames
    share = imu_cpu_ms / n_frames + rest_ms
    # The decoder's own threads and the frames grabbed but skipped, per frame processed.
    decode_share = (decoder_ms + skipped_ms) / n_frames
    own = {seq: sum(stage_ms[s].get(seq, 0.0) for s in STAGES if s != "decode") for seq in in_mode}
    excl = [own[seq] + share for seq in sorted(in_mode)]
    incl = [own[seq] + share + stage_ms["decode"].get(seq, 0.0) + decode_share for seq in sorted(in_mode)]
    # The per-second work (IMU path and the rest) as it would be shared at the camera's rate.
    nominal_share = share * len(frames) / seconds / nominal_fps
    excl_nominal = [own[seq] + nominal_share for seq in sorted(in_mode)]
    incl_nominal = [
        own[seq] + nominal_share + stage_ms["decode"].get(seq, 0.0) + decode_share for seq in sorted(in_mode)
    ]
    return {
        "mode": mode,
        "frames": len(in_mode),
        "frames_all_modes": len(frames),
        "fps": round(len(frames) / seconds, 2),
        "skipped": skipped,
        "stages_ms": {s: _pct([stage_ms[s].get(seq, 0.0) for seq in sorted(in_mode)]) for s in STAGES},
        "frame_excl_decode_ms": _pct(excl),
        "frame_incl_decode_ms": _pct(incl),
        "imu_and_rest_ms_per_frame": round(share, 3),
        "at_nominal_fps": {
            "fps": nominal_fps,
            "frame_excl_decode_ms": _pct(excl_nominal),
            "frame_incl_decode_ms": _pct(incl_nominal),
        },
        "decoder_threads_and_skipped_ms_per_frame": round(decode_share, 3),
        "decode_ms_per_frame": round(decode_share + sum(stage_ms["decode"].values()) / n_frames, 3),
        "process_ms_per_frame": round(process_ms / n_frames, 3),
        "process_cpu_percent": round(100.0 * process_ms / 1e3 / seconds, 1),
        "threads_ms_per_frame": {k: round(v / n_frames, 3) for k, v in sorted(threads.items())},
        # Per second: each thread's wait for a CPU while runnable (the host's load, not the daemon's).
        "threads_runqueue_wait_ms_per_s": {k: round(v, 1) for k, v in sorted(runqueue.items())},
        "periodic_ms_per_frame": {k: round(v / n_frames, 3) for k, v in sorted(periodic.items())},
        "loop_callbacks_per_s": loop_callbacks(profile.get("callbacks", {}), t0, t1),
        "loop_stalls": loop_stalls(profile.get("loop_stalls", []), t0, t1),
        "imu": {
            "n": len(imu),
            "rate_hz": round(len(imu) / seconds, 1),
            "latency_ms": _pct([lat / 1e6 for lat, _ in imu]),
            "cpu_us": _pct([cpu / 1e3 for _, cpu in imu]),
        },
        "camera_source": raw["status"].get("camera_source"),
        "load_average": [round(x, 2) for x in raw["load"][0] + raw["load"][1]],
    }


def loop_callbacks(callbacks: dict[str, list[int]], t0_ns: int, t1_ns: int, top: int = 12) -> dict[str, Any]:
    """The event loop's callbacks in the whole seconds of the window: calls and CPU ms per second,
    the costliest first (daemon/stages.py, ``profile_event_loop``)."""
    first_s, last_s = -(-t0_ns // 1_000_000_000), t1_ns // 1_000_000_000  # whole seconds inside
    totals: dict[str, list[int]] = {}
    for key, (calls, cpu_ns) in callbacks.items():
        second, _, name = key.partition(" ")
        if first_s <= int(second) < last_s:
            entry = totals.setdefault(name, [0, 0])
            entry[0] += calls
            entry[1] += cpu_ns
    span_s = max(1, last_s - first_s)
    ranked = sorted(totals.items(), key=lambda kv: -kv[1][1])
    return {
        "seconds": span_s,
        "cpu_ms": round(sum(v[1] for v in totals.values()) / 1e6 / span_s, 2),
        "top": {
            name: {"calls": round(c / span_s, 1), "cpu_ms": round(ns / 1e6 / span_s, 2)}
            for name, (c, ns) in ranked[:top]
        },
    }


def loop_stalls(stalls: list[list[Any]], t0_ns: int, t1_ns: int, worst: int = 5) -> dict[str, Any]:
    """The callbacks that held the event loop for 5 ms or more (wall) in the window, and the worst:
    their wall against their own CPU says whether the daemon's work or the host (its other
    threads, other processes) held the IMU samples up."""
    inside = sorted((s for s in stalls if t0_ns <= s[0] < t1_ns), key=lambda s: -s[1])
    return {
        "n": len(inside),
        "wall_ms": round(sum(s[1] for s in inside) / 1e6, 1),
        "worst": [
            {"wall_ms": round(wall / 1e6, 2), "cpu_ms": round(cpu / 1e6, 2), "name": name}
            for _, wall, cpu, name in inside[:worst]
        ],
    }


def _thread_group(name: str | None, comm: str) -> str:
    if comm.startswith("av:"):
        return comm.rstrip("0123456789")  # FFmpeg's decoder threads, av:h264:df0, df1, ...
    if name is None:
        return "native (OpenCV's pool, other)"
    if name.startswith("camera:"):
        return "camera"
    if name.startswith("vision"):
        return "vision"
    return name


def machine() -> dict[str, Any]:
    import cv2

    model = platform.machine()
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text(encoding="ascii", errors="replace")
        model = next(
            (line.split(":", 1)[1].strip() for line in cpuinfo.splitlines() if line.startswith("model name")), model
        )
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(), "opencv": cv2.__version__}


def _table(rows: list[dict[str, Any]]) -> str:
    head = f"{'video':<14}{'mode':<8}{'fps':>6}{'decode ms/f':>12}{'excl p50':>10}{'excl p99':>10}{'incl p50':>10}"
    head += f"{'@cam p50':>9}{'@cam p99':>9}{'@cam incl':>10}{'proc ms/f':>10}{'IMU p99 ms':>11}{'load':>6}"
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['video']:<14}{r['mode']:<8}{r['fps']:>6}{_f(r['decode_ms_per_frame']):>12}"
            f"{_f(r['frame_excl_decode_ms']['p50']):>10}{_f(r['frame_excl_decode_ms']['p99']):>10}"
            f"{_f(r['frame_incl_decode_ms']['p50']):>10}{_f(r['at_nominal_fps']['frame_excl_decode_ms']['p50']):>9}"
            f"{_f(r['at_nominal_fps']['frame_excl_decode_ms']['p99']):>9}"
            f"{_f(r['at_nominal_fps']['frame_incl_decode_ms']['p50']):>10}{r['process_ms_per_frame']:>10}"
            f"{_f(r['imu']['latency_ms']['p99']):>11}{r['load_average'][3]:>6}"
        )
    return "\n".join(lines)


def _f(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--codec", choices=("h264", "mjpeg", "all"), default="all")
    parser.add_argument("--scene", choices=("track", "search", "all"), default="all")
    parser.add_argument("--seconds", type=float, default=20.0, help="the measured window (default 20)")
    parser.add_argument("--warmup", type=float, default=5.0, help="after TRACK (or the camera) is up")
    parser.add_argument("--clip-seconds", type=float, default=10.0, help="the rendered clip, played in a loop")
    parser.add_argument(
        "--config", type=Path, default=SHIPPED_CONFIG, help="the base config (default config/pbvs.toml)"
    )
    parser.add_argument("--set", type=parse_set, action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--half-size",
        action="store_true",
        help="the ladder's 960x540 rung: camera.width_px x height_px halved and the intrinsics with them",
    )
    parser.add_argument("--clips", type=Path, default=Path(tempfile.gettempdir()) / "pbvs-cpu-budget")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the JSON document here")
    args = parser.parse_args(argv)
    if args.half_size:
        args.set = half_size_keys(args.config) + args.set
    args.clips.mkdir(parents=True, exist_ok=True)
    every_n = next((v for k, v in args.set if k == ["camera", "process_every_n"]), 1)
    nominal_fps = FRAME_RATE_HZ / every_n
    codecs = ("h264", "mjpeg") if args.codec == "all" else (args.codec,)
    scenes = ("track", "search") if args.scene == "all" else (args.scene,)
    rows = []
    for codec in codecs:
        for scene in scenes:
            suffix = ".mp4" if codec == "h264" else ".avi"
            rate = f"-{H264_BITRATE}" if codec == "h264" else ""
            name = f"{scene}-{codec}{rate}-{args.clip_seconds:g}s{suffix}"
            print(f"# rendering {name}" if not (args.clips / name).exists() else f"# {name}", file=sys.stderr)
            clip = render_clip(args.clips / name, codec=codec, landmark=scene == "track", seconds=args.clip_seconds)
            with tempfile.TemporaryDirectory(prefix="pbvs-cpu-budget-") as work:
                raw = run_daemon(clip, Path(work), args, scene=scene)
            row = {
                "video": f"1080p30 {codec}",
                "scene": scene,
                **summarise(raw, "TRACK" if scene == "track" else "SEARCH", nominal_fps),
            }
            rows.append(row)
            print(_table([row]).splitlines()[-1], file=sys.stderr)
            loop = row["loop_callbacks_per_s"]
            print(
                f"#   the event loop: {loop['cpu_ms']} ms of CPU per second; the costliest callbacks:", file=sys.stderr
            )
            for name, cost in loop["top"].items():
                print(f"#     {cost['cpu_ms']:8.2f} ms/s {cost['calls']:7.1f} calls/s  {name}", file=sys.stderr)
            waits = row["threads_runqueue_wait_ms_per_s"]
            print(f"#   waiting for a CPU while runnable, ms/s (the host's load): {waits}", file=sys.stderr)
            stalls = row["loop_stalls"]
            print(
                f"#   the loop held >= 5 ms: {stalls['n']} times, {stalls['wall_ms']} ms in all; the worst:",
                file=sys.stderr,
            )
            for stall in stalls["worst"]:
                print(
                    f"#     {stall['wall_ms']:8.2f} ms wall {stall['cpu_ms']:7.2f} ms CPU  {stall['name']}",
                    file=sys.stderr,
                )
    document = {
        "machine": machine(),
        "config": str(args.config),
        "set": {".".join(k): v for k, v in args.set},
        "seconds": args.seconds,
        "runs": rows,
    }
    print(_table(rows))
    print(json.dumps(document))
    if args.json is not None:
        args.json.write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
