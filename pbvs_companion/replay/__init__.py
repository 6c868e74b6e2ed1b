"""``pbvs-companion replay``: a recording's inputs through a fresh estimation chain, scored like ``sim``.

The tracker, the servo and the GNSS monitor are not re-run: their effects are the recording's
(docs/replay.md).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import events
from pbvs_companion.config import PbvsConfig, parse_config
from pbvs_companion.daemon.recorder import Entry, ReadState, iter_entries
from pbvs_companion.errors import ConfigError, InputError
from pbvs_companion.estimation.chain import EstimationPipeline, FixResult
from pbvs_companion.fc.monitor import is_good
from pbvs_companion.files import check_input_file
from pbvs_companion.messages import (
    BaroSample,
    Detection,
    GnssReport,
    ImuSample,
    PositionEstimate,
    VehicleAttitude,
    VehicleVelocity,
)
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.report import RunTrace, build_report, estimates_ne_m, summary_stats

_NS = 1_000_000_000
# A reference sample is interpolated between neighbours at most this far apart, and extrapolated
# at most this far past the ends: GNSS streams at 1-10 Hz, the simulator's truth at 20 Hz.
_MAX_TRUTH_GAP_S = 0.2
_MAX_GNSS_GAP_S = 1.5
_INPUT_KINDS = frozenset({"ImuSample", "BaroSample", "GnssReport", "VehicleAttitude", "VehicleVelocity", "Detection"})
# Config keys a replay re-runs (by dotted prefix); the others (tracker, servo, FC output, daemon)
# acted in flight and their effect is the recording's.
REPLAYED_KEYS: tuple[str, ...] = (
    "version",
    "site",
    "camera",
    "estimation",
    "vision.center_sigma_px",
    "vision.chessboard_pattern",
    "fc.gnss",
)

FloatArray = NDArray[np.float64]


@dataclasses.dataclass(slots=True)
class ReplayResult:
    """What a replay produced: the sim-style report and trace, and what it read.

    ``recorded``/``replayed`` are the position estimates of the recording and of the replay
    (``(t_ns, estimate)``); ``fixes`` every replayed fix with the filter's verdict.
    """

    report: dict[str, Any]
    trace: RunTrace
    config: PbvsConfig
    reference: str
    fixes: list[FixResult]
    recorded: list[tuple[int, PositionEstimate]]
    replayed: list[tuple[int, PositionEstimate]]
    records: int
    samples: int
    dropped: int
    cut_off: bool
    wall_s: float


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def replay_config(header: dict[str, Any], override: dict[str, Any] | None = None) -> PbvsConfig:
    """The recording's daemon config with ``override``'s keys on top (TOML tables merge, values replace).

    A WMM declination without a date takes the recording's date, as the daemon did in flight.
    """
    recorded = header.get("config")
    if isinstance(recorded, str):
        import tomllib

        try:
            data: dict[str, Any] = tomllib.loads(recorded)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"the recording's config is not valid TOML: {exc}") from None
    elif isinstance(recorded, dict):
        data = recorded
    elif override is not None:
        data = {}
    else:
        raise InputError("the recording holds no daemon config: pass --config FILE")
    data = _merge(data, override or {})
    site = data.get("site")
    wall_ns = header.get("wall_ns")
    if isinstance(site, dict) and isinstance(wall_ns, int):
        decl = site.get("declination")
        decl = decl if isinstance(decl, dict) else {}
        if decl.get("source", "wmm") == "wmm" and decl.get("date") is None:
            date = dt.datetime.fromtimestamp(wall_ns / _NS, dt.UTC).date().isoformat()
            data = _merge(data, {"site": {"declination": {**decl, "date": date}}})
    return parse_config(data)


def ignored_keys(override: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys of ``override`` that a replay cannot re-run (see :data:`REPLAYED_KEYS`)."""
    out: list[str] = []
    for key, value in override.items():
        path = f"{prefix}{key}"
        if any(path == k or path.startswith(k + ".") for k in REPLAYED_KEYS):
            continue
        if isinstance(value, dict) and any(k.startswith(path + ".") for k in REPLAYED_KEYS):
            out += ignored_keys(value, path + ".")
        else:
            out.append(path)
    return out


def _interp(
    t: FloatArray, t_ref: FloatArray, x_ref: FloatArray, max_gap_s: float, v_ref: FloatArray | None = None
) -> FloatArray:
    """``x_ref`` at ``t``; NaN across gaps wider than ``max_gap_s`` or that far past the ends.

    Linear, or with the rates ``v_ref`` cubic Hermite (the truth between its 20 Hz samples to
    a micrometre while the vehicle accelerates, where linear is off by a few tenths of a mm).
    """
    out = np.full(t.shape, math.nan)
    if t_ref.size == 0 or t.size == 0:
        return out
    if t_ref.size == 1:
        near = np.abs(t - t_ref[0]) <= max_gap_s
        out[near] = x_ref[0] + (0.0 if v_ref is None else v_ref[0] * (t[near] - t_ref[0]))
        return out
    i = np.clip(np.searchsorted(t_ref, t), 1, t_ref.size - 1)
    t0, t1 = t_ref[i - 1], t_ref[i]
    h = np.where(t1 > t0, t1 - t0, 1.0)
    w = (t - t0) / h
    if v_ref is None:
        value = x_ref[i - 1] + w * (x_ref[i] - x_ref[i - 1])
    else:
        w = np.clip(w, 0.0, 1.0)
        h00, h10, h01, h11 = 2 * w**3 - 3 * w**2 + 1, w**3 - 2 * w**2 + w, -2 * w**3 + 3 * w**2, w**3 - w**2
        value = h00 * x_ref[i - 1] + h10 * h * v_ref[i - 1] + h01 * x_ref[i] + h11 * h * v_ref[i]
        # Past the ends: along the end sample's rate.
        value = np.where(t < t_ref[0], x_ref[0] + v_ref[0] * (t - t_ref[0]), value)
        value = np.where(t > t_ref[-1], x_ref[-1] + v_ref[-1] * (t - t_ref[-1]), value)
    inside = (t >= t_ref[0]) & (t <= t_ref[-1]) & (t1 - t0 <= max_gap_s)
    before = (t < t_ref[0]) & (t_ref[0] - t <= max_gap_s)
    after = (t > t_ref[-1]) & (t - t_ref[-1] <= max_gap_s)
    ok = inside | before | after
    out[ok] = value[ok]
    return out


def replay_file(path: Path, *, override: dict[str, Any] | None = None) -> ReplayResult:
    """Re-run attitude, height, fix and filter on the recording at ``path``; score it.

    Every record is validated as it is read (:func:`pbvs_companion.daemon.recorder.iter_entries`):
    a wrong one is an InputError naming its line; a cut-off end is where the replay stops.
    """
    wall0 = time.monotonic()
    path = check_input_file(path)
    state = ReadState()
    entries = iter_entries(path, state)
    header = next(entries).record
    config, pipeline = _replay_chain(header, override)
    run = _Collector(pipeline, config.fc.gnss)
    for entry in entries:
        try:
            run.feed(entry)
        except KeyError as exc:
            raise InputError(f"{path}:{entry.line}: {entry.record['kind']}.{exc.args[0]}: missing") from None
        except (ValueError, ArithmeticError) as exc:
            raise InputError(f"{path}:{entry.line}: {entry.record['kind']}: cannot be replayed: {exc}") from None
    if not run.n_records:
        raise InputError(f"{str(path)!r} holds a header and no records")
    recorded_t0_ns: int | None = header.get("t0_ns")
    t0_ns = run.first_ns if recorded_t0_ns is None else recorded_t0_ns
    ref = config.site.all_landmarks[0]
    trace, reference, scored = _trace(run, header, path.name, t0_ns, (ref.lat_deg, ref.lon_deg))
    report = build_report(trace)
    report["replay"] = {
        "file": str(path),
        "reference": reference,
        "estimates": len(run.replayed),
        "estimates_scored": scored,
        "fixes": len(run.fixes),
        "fixes_accepted": sum(1 for f in run.fixes if f.accepted),
        "recorded_estimates": len(run.recorded),
        "vs_recorded_m": summary_stats(_vs_recorded(run.recorded, run.replayed, ref.lat_deg, ref.lon_deg)),
        "records": run.n_records,
        "samples": run.n_samples,
        "dropped": state.dropped,
        "cut_off": state.cut_off,
        "capped": state.capped,
        "ignored_keys": ignored_keys(override or {}),
    }
    wall_s = time.monotonic() - wall0
    report["replay"]["wall_s"] = wall_s
    return ReplayResult(
        report=report,
        trace=trace,
        config=config,
        reference=reference,
        fixes=run.fixes,
        recorded=run.recorded,
        replayed=run.replayed,
        records=run.n_records,
        samples=run.n_samples,
        dropped=state.dropped,
        cut_off=state.cut_off,
        wall_s=wall_s,
    )


def _replay_chain(header: dict[str, Any], override: dict[str, Any] | None) -> tuple[PbvsConfig, EstimationPipeline]:
    """The config to replay with and a fresh estimation chain built from it; InputError in one line."""
    from pbvs_companion.daemon.startup import intrinsics_from_config, site_declination_rad

    try:
        config = replay_config(header, override)
        pipeline = EstimationPipeline(config, intrinsics_from_config(config), site_declination_rad(config))
    except ConfigError as exc:
        # One line: which key of which config is wrong.
        raise InputError(f"config: {exc}") from None
    return config, pipeline


@dataclasses.dataclass(frozen=True, slots=True)
class _Reference:
    """What the replayed estimates are scored against: the recorded truth, or the FC's good GNSS."""

    name: str
    t_s: FloatArray
    north_m: FloatArray
    east_m: FloatArray
    vel: tuple[FloatArray, FloatArray] | None
    max_gap_s: float

    def at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        vel = self.vel
        north = _interp(t_s, self.t_s, self.north_m, self.max_gap_s, None if vel is None else vel[0])
        east = _interp(t_s, self.t_s, self.east_m, self.max_gap_s, None if vel is None else vel[1])
        return north, east


def _reference(
    run: _Collector, rel_s: Callable[[list[int]], FloatArray], gnss_t: FloatArray, gnss_ne: FloatArray
) -> _Reference:
    truth = run.truth
    if not truth:
        good = np.array([g[3] for g in run.gnss], dtype=bool)
        return _Reference("gnss", gnss_t[good], gnss_ne[good, 0], gnss_ne[good, 1], None, _MAX_GNSS_GAP_S)
    truth.sort(key=lambda x: x[0])  # the samples at detections come in exposure order, late
    vel = np.array([x[3] for x in truth]), np.array([x[4] for x in truth])
    known = bool(np.isfinite(vel[0]).all() and np.isfinite(vel[1]).all())
    north, east = np.array([x[1] for x in truth]), np.array([x[2] for x in truth])
    return _Reference("truth", rel_s([x[0] for x in truth]), north, east, vel if known else None, _MAX_TRUTH_GAP_S)


def _trace(
    run: _Collector, header: dict[str, Any], name: str, t0_ns: int, ref_lat_lon: tuple[float, float]
) -> tuple[RunTrace, str, int]:
    """The run as the sim report reads it, the reference's name, and how many estimates it scored."""

    def rel_s(t_ns_list: list[int]) -> FloatArray:
        return (np.asarray(t_ns_list, dtype=np.int64) - t0_ns).astype(float) / _NS

    ref_lat, ref_lon = ref_lat_lon
    est_t = rel_s([t for t, _ in run.replayed])
    ne, cov = estimates_ne_m((e for _, e in run.replayed), ref_lat, ref_lon)
    gnss_t = rel_s([g[0] for g in run.gnss])
    gnss_ne = np.array([local_ne_m(ref_lat, ref_lon, g[1], g[2]) for g in run.gnss]).reshape(-1, 2)
    reference = _reference(run, rel_s, gnss_t, gnss_ne)
    ref_fix_n, ref_fix_e = reference.at(est_t)
    scored = np.isfinite(ref_fix_n) & np.isfinite(ref_fix_e)
    is_truth = reference.name == "truth"
    scenario = header.get("scenario")
    scenario = scenario if isinstance(scenario, dict) else {}
    trace = RunTrace(
        scenario=str(scenario.get("name", name)),
        seed=int(scenario.get("seed", 0)),
        duration_s=(max(run.last_ns, t0_ns) - t0_ns) / _NS,
        ref_lat_deg=ref_lat,
        ref_lon_deg=ref_lon,
        fix_t_s=est_t[scored],
        fix_north_m=ne[scored, 0],
        fix_east_m=ne[scored, 1],
        fix_cov_ne_m2=cov[scored],
        truth_fix_north_m=ref_fix_n[scored],
        truth_fix_east_m=ref_fix_e[scored],
        frame_t_s=rel_s([f[0] for f in run.frames]),
        frame_locked=np.array([f[1] for f in run.frames], dtype=bool),
        latency_ms=np.asarray(run.latencies_ms, dtype=float),
        engaged_t_s=np.concatenate([[0.0], rel_s([x[0] for x in run.transitions])]),
        engaged=np.array([False] + [x[1] for x in run.transitions], dtype=bool),
        truth_t_s=reference.t_s if is_truth else np.empty(0),
        truth_north_m=reference.north_m if is_truth else np.empty(0),
        truth_east_m=reference.east_m if is_truth else np.empty(0),
        gnss_t_s=gnss_t,
        gnss_north_m=gnss_ne[:, 0],
        gnss_east_m=gnss_ne[:, 1],
        first_track_t_s=None if run.first_track_ns is None else (run.first_track_ns - t0_ns) / _NS,
    )
    return trace, reference.name, int(np.count_nonzero(scored))


@dataclasses.dataclass(slots=True)
class _Collector:
    """Feeds the recording's inputs to the pipeline, in order, and keeps what the report scores."""

    pipeline: EstimationPipeline
    monitor_cfg: Any
    engaged: bool = False
    gnss_trusted: bool = True  # the daemon's LearningTrust records: what it learned from and fused
    fc_velocity_trusted: bool = True
    fixes: list[FixResult] = dataclasses.field(default_factory=list)
    replayed: list[tuple[int, PositionEstimate]] = dataclasses.field(default_factory=list)
    recorded: list[tuple[int, PositionEstimate]] = dataclasses.field(default_factory=list)
    truth: list[tuple[int, float, float, float, float]] = dataclasses.field(default_factory=list)
    gnss: list[tuple[int, float, float, bool]] = dataclasses.field(default_factory=list)
    frames: list[tuple[int, bool]] = dataclasses.field(default_factory=list)
    transitions: list[tuple[int, bool]] = dataclasses.field(default_factory=list)
    latencies_ms: list[float] = dataclasses.field(default_factory=list)
    first_track_ns: int | None = None
    first_ns: int = 0
    last_ns: int = 0
    n_records: int = 0
    n_samples: int = 0

    def feed(self, entry: Entry) -> None:
        record, message = entry.record, entry.message
        kind, t_ns = record["kind"], record["t_ns"]
        if not self.n_records:
            self.first_ns = t_ns
        self.n_records += 1
        self.last_ns = max(self.last_ns, t_ns)
        if message is not None:
            self.n_samples += kind in _INPUT_KINDS
            self._message(message, t_ns)
        elif kind == events.Transition.KIND:
            self.engaged = record["engaged"]
            self.transitions.append((t_ns, self.engaged))
        elif kind == events.LearningTrust.KIND:
            self.gnss_trusted = record["gnss_trusted"]
            self.fc_velocity_trusted = record["fc_velocity_trusted"]
        elif kind == events.TruthSample.KIND:
            vn, ve = record.get("vel_north_m_s"), record.get("vel_east_m_s")
            vel = (float(vn), float(ve)) if vn is not None and ve is not None else (math.nan, math.nan)
            self.truth.append((t_ns, float(record["north_m"]), float(record["east_m"]), *vel))
        elif kind == events.FrameProcessed.KIND:
            self.frames.append((t_ns, record.get("detections", 0) > 0))
        elif kind == events.ModeSwitch.KIND and record.get("mode") == "TRACK" and self.first_track_ns is None:
            self.first_track_ns = t_ns
        elif kind == events.FcSent.KIND and "estimate_t_ns" in record:
            self.latencies_ms.append((t_ns - record["estimate_t_ns"]) / 1e6)

    def _message(self, message: Any, t_ns: int) -> None:
        pipeline = self.pipeline
        if isinstance(message, ImuSample):
            pipeline.on_imu(message)
        elif isinstance(message, BaroSample):
            pipeline.on_baro(message)
        elif isinstance(message, GnssReport):
            pipeline.on_gnss(message, engaged=self.engaged or not self.gnss_trusted)
            if message.fix_type >= 3 and math.isfinite(message.lat_deg) and math.isfinite(message.lon_deg):
                self.gnss.append((t_ns, message.lat_deg, message.lon_deg, is_good(message, self.monitor_cfg)))
        elif isinstance(message, VehicleAttitude):
            pipeline.on_vehicle_attitude(message)
        elif isinstance(message, VehicleVelocity):
            if self.fc_velocity_trusted:  # held by the daemon while the FC's EKF followed a suspect GNSS
                pipeline.on_vehicle_velocity(message)
        elif isinstance(message, Detection):
            landmark = pipeline.landmark_for(message)
            result = pipeline.on_detection(message, landmark) if landmark is not None else None
            if result is not None:
                self.fixes.append(result)
                if result.estimate is not None:
                    self.replayed.append((result.estimate.t_ns, result.estimate))
        elif isinstance(message, PositionEstimate):
            self.recorded.append((message.t_ns, message))


def _vs_recorded(
    recorded: list[tuple[int, PositionEstimate]],
    replayed: list[tuple[int, PositionEstimate]],
    ref_lat_deg: float,
    ref_lon_deg: float,
) -> FloatArray:
    """Horizontal distance (m) between the replayed and the recorded estimate at each common time."""
    by_t = dict(recorded)
    out = []
    for t_ns, est in replayed:
        live = by_t.get(t_ns)
        if live is None:
            continue
        n0, e0 = local_ne_m(ref_lat_deg, ref_lon_deg, live.lat_deg, live.lon_deg)
        n1, e1 = local_ne_m(ref_lat_deg, ref_lon_deg, est.lat_deg, est.lon_deg)
        out.append(math.hypot(n1 - n0, e1 - e0))
    return np.asarray(out, dtype=float)


__all__ = ["REPLAYED_KEYS", "ReplayResult", "ignored_keys", "replay_config", "replay_file"]
