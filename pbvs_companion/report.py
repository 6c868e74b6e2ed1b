"""The accuracy report of a run, for ``sim`` and ``replay``: the paper's Table 2 statistics, lock,
rate, latency and servo, from a :class:`RunTrace` (docs/simulator.md, "The report").
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbvs_companion.messages import PositionEstimate
from pbvs_companion.model.geodesy import local_ne_m

FloatArray = NDArray[np.float64]
STAT_KEYS: tuple[str, ...] = ("mean", "median", "p75", "p25", "max", "min", "rmse")
_ROW_LABELS = {
    "mean": "mean",
    "median": "median",
    "p75": "75th pct",
    "p25": "25th pct",
    "max": "max",
    "min": "min",
    "rmse": "RMSE",
}

# The paper's Table 2 error radius (m): field test ("Actual") and AirSim ("Simulate").
PAPER_FIELD_ERROR_RADIUS_M = {
    "mean": 0.8744,
    "median": 0.8282,
    "p75": 1.427,
    "p25": 0.2428,
    "max": 2.3541,
    "min": 0.0149,
    "rmse": 1.0786,
}
PAPER_SIM_ERROR_RADIUS_M = {
    "mean": 0.1103,
    "median": 0.1268,
    "p75": 0.1502,
    "p25": 0.0729,
    "max": 0.1789,
    "min": 0.0011,
    "rmse": 0.1211,
}
_SERVO_REFERENCE_WINDOW_S = 0.3  # the step must show this soon after the kick; settled this long before it
# A gap in the detections longer than this within the step's window is a lost lock (30 fps: 6 frames).
SERVO_MAX_GAP_S = 0.2


def _empty() -> FloatArray:
    return np.empty(0)


@dataclass(frozen=True, slots=True, eq=False)  # holds arrays: compare fields, not objects
class RunTrace:
    """What a run recorded. Times are scenario seconds; positions metres north/east of landmark 0.

    * ``fix_*`` (n,): the position estimates the daemon sent, at their exposure times, with the
      truth at those times and the filter's covariance ``fix_cov_ne_m2`` (n, 2, 2);
    * ``frame_t_s``/``frame_locked`` (m,): every frame processed and whether the target was
      tracked in it (state TRACK);
    * ``latency_ms`` (k,): exposure to FC message sent, one per message;
    * ``engaged_t_s``/``engaged`` (j,): samples of the daemon's engaged flag;
    * ``truth_*``: dense truth for the plot; ``gnss_*``: the GNSS positions the FC saw;
    * ``servo_t_s``/``servo_error_px`` (p,)/(p, 2): the tracker's pixel error at each detection's
      exposure, for servo-step, with the step's time, (du, dv), tolerance and window.
    """

    scenario: str
    seed: int
    duration_s: float
    ref_lat_deg: float = 0.0
    ref_lon_deg: float = 0.0
    fix_t_s: FloatArray = field(default_factory=_empty)
    fix_north_m: FloatArray = field(default_factory=_empty)
    fix_east_m: FloatArray = field(default_factory=_empty)
    fix_cov_ne_m2: FloatArray = field(default_factory=lambda: np.empty((0, 2, 2)))
    truth_fix_north_m: FloatArray = field(default_factory=_empty)
    truth_fix_east_m: FloatArray = field(default_factory=_empty)
    frame_t_s: FloatArray = field(default_factory=_empty)
    frame_locked: NDArray[np.bool_] = field(default_factory=lambda: np.empty(0, dtype=bool))
    latency_ms: FloatArray = field(default_factory=_empty)
    engaged_t_s: FloatArray = field(default_factory=_empty)
    engaged: NDArray[np.bool_] = field(default_factory=lambda: np.empty(0, dtype=bool))
    truth_t_s: FloatArray = field(default_factory=_empty)
    truth_north_m: FloatArray = field(default_factory=_empty)
    truth_east_m: FloatArray = field(default_factory=_empty)
    gnss_t_s: FloatArray = field(default_factory=_empty)
    gnss_north_m: FloatArray = field(default_factory=_empty)
    gnss_east_m: FloatArray = field(default_factory=_empty)
    servo_t_s: FloatArray = field(default_factory=_empty)
    servo_error_px: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    servo_step_t_s: float | None = None
    first_track_t_s: float | None = None
    servo_tolerance_px: float = 5.0
    servo_step_px: tuple[float, float] | None = None
    servo_window_s: float | None = None


@dataclass(frozen=True, slots=True)
class ServoStepResult:
    """The visual servo's step response (docs/simulator.md, "The report").

    ``measured`` False means no step response could be read from the trace (``reason`` says why):
    then ``settle_s`` and ``overshoot`` are None. Measured, ``settle_s`` is None if the error never
    came back within the tolerance for good.
    """

    measured: bool
    reason: str
    settle_s: float | None
    overshoot: float | None
    step_px: float
    seen_px: float
    # The largest error in the 0.3 s before the step: the hover's own wander, which the overshoot
    # (a fraction of the step) and the settle (against the tolerance) include.
    hover_px: float | None = None

    @classmethod
    def not_measured(cls, reason: str, step_px: float = 0.0, seen_px: float = 0.0) -> ServoStepResult:
        return cls(False, reason, None, None, step_px, seen_px)


def estimates_ne_m(
    estimates: Iterable[PositionEstimate], ref_lat_deg: float, ref_lon_deg: float
) -> tuple[FloatArray, FloatArray]:
    """The estimates in metres north/east of the reference, (n, 2), and their covariances, (n, 2, 2)."""
    items = list(estimates)
    ne = np.array([local_ne_m(ref_lat_deg, ref_lon_deg, e.lat_deg, e.lon_deg) for e in items], dtype=float)
    cov = np.array([e.cov_ne_m2 for e in items], dtype=float)
    return ne.reshape(-1, 2), cov.reshape(-1, 2, 2)


def _num(x: float) -> float | None:
    """A JSON-safe float: NaN and infinities become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def summary_stats(values: ArrayLike) -> dict[str, float | None]:
    """mean, median, p75, p25, max, min and RMSE of ``values`` (all None when empty)."""
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict.fromkeys(STAT_KEYS)
    return {
        "mean": _num(np.mean(x)),
        "median": _num(np.median(x)),
        "p75": _num(np.percentile(x, 75.0)),
        "p25": _num(np.percentile(x, 25.0)),
        "max": _num(np.max(x)),
        "min": _num(np.min(x)),
        "rmse": _num(math.sqrt(float(np.mean(x**2)))),
    }


def engaged_intervals(t_s: ArrayLike, engaged: ArrayLike, end_s: float) -> list[list[float]]:
    """[[start, end], ...] of the runs where ``engaged`` is true; one still open ends at ``end_s``."""
    t = np.asarray(t_s, dtype=float)
    on = np.asarray(engaged, dtype=bool)
    intervals: list[list[float]] = []
    start: float | None = None
    for ti, flag in zip(t.tolist(), on.tolist(), strict=True):
        if flag and start is None:
            start = ti
        elif not flag and start is not None:
            intervals.append([round(start, 3), round(ti, 3)])
            start = None
    if start is not None:
        intervals.append([round(start, 3), round(max(end_s, start), 3)])
    return intervals


def servo_step_metrics(
    t_s: ArrayLike,
    error_px: ArrayLike,
    step_t_s: float | None = None,
    tolerance_px: float = 5.0,
    *,
    step_px: tuple[float, float] | None = None,
    window_s: float | None = None,
    max_gap_s: float = SERVO_MAX_GAP_S,
) -> ServoStepResult:
    """Settle time and overshoot of the pixel error's response to a step at ``step_t_s``.

    ``error_px``: (n,) signed or (n, 2) image vectors (detected minus aim point), at ``t_s``.
    ``step_px``: the step's (du, dv) when known (the simulator's kick); otherwise the largest
    error in the first 0.3 s after the step. Judged from ``step_t_s`` (default: the first sample)
    for ``window_s`` (default: to the last sample). Not measured when the detections stop for more
    than ``max_gap_s`` from 0.3 s before the step to the window's end (lock lost), when the error
    was already a quarter of the step off in those 0.3 s, or when no step of half its size (and
    twice the tolerance) shows within 0.3 s. Settle: from the step until the error is within
    ``tolerance_px`` for the rest of the window (0.3 s at least). Overshoot: the farthest the
    error goes past zero against the step, after its peak, as a fraction of the step.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    e = np.asarray(error_px, dtype=float)
    if e.ndim == 1:
        e = np.column_stack([e, np.zeros_like(e)])
    known_px = 0.0 if step_px is None else math.hypot(*step_px)
    if t.size == 0:
        return ServoStepResult.not_measured("no detections", known_px)
    t0 = float(t[0]) if step_t_s is None else float(step_t_s)
    t_end = float(t[-1]) if window_s is None else t0 + window_s
    # The lock is judged from 0.3 s before the step when the trace goes back that far.
    t_lock = t0 - _SERVO_REFERENCE_WINDOW_S if t[0] < t0 else t0
    judged = (t >= t_lock) & (t <= t_end)
    t, e = t[judged], e[judged]
    gaps = np.diff(np.concatenate([[t_lock], t, [t_end]]))
    if gaps.size and float(np.max(gaps)) > max_gap_s:
        at = float(np.concatenate([[t_lock], t])[int(np.argmax(gaps))])
        return ServoStepResult.not_measured(
            f"lock lost: no detection for {float(np.max(gaps)):.2f} s from {at:.2f} s", known_px
        )
    mag = np.hypot(e[:, 0], e[:, 1])
    after = t >= t0
    early = after & (t <= t0 + _SERVO_REFERENCE_WINDOW_S)
    if step_px is None:
        ref = int(np.argmax(np.where(early, mag, -1.0)))
        step = float(mag[ref])
        direction = e[ref] / step if step > 0.0 else np.array([1.0, 0.0])
    else:
        step = math.hypot(*step_px)
        direction = np.asarray(step_px, dtype=float) / step
    along = e @ direction
    ref = int(np.argmax(np.where(early, along, -np.inf)))
    seen = float(along[ref])
    if seen < max(0.5 * step, 2.0 * tolerance_px):
        return ServoStepResult.not_measured(
            f"no step seen: largest error along it {seen:.1f} px in the {_SERVO_REFERENCE_WINDOW_S} s after "
            f"{t0:.2f} s (step {step:.0f} px)",
            step,
            seen,
        )
    off_before = float(np.max(mag[~after], initial=0.0))
    if step > 0.0 and off_before > 0.25 * step:
        return ServoStepResult.not_measured(
            f"not on the landmark before the step: {off_before:.0f} px off in the {_SERVO_REFERENCE_WINDOW_S} s before",
            step,
            seen,
        )
    overshoot = max(0.0, -float(np.min(along[ref:]))) / step
    outside = np.nonzero(after & (mag > tolerance_px))[0]  # not empty: the step itself is outside
    settle_t = float(t[outside[-1] + 1]) if outside[-1] + 1 < t.size else math.inf
    settle = settle_t - t0 if t_end - settle_t >= _SERVO_REFERENCE_WINDOW_S else None
    return ServoStepResult(True, "", settle, overshoot, step, seen, off_before)


def lock_gaps(frame_t_s: NDArray[np.float64], locked: NDArray[np.bool_], most: int = 5) -> list[list[float]]:
    """The longest runs of frames without the target, ``[start_s, length_s]``, longest first: where
    a run's lock fraction went (a run that ends untracked ends its last gap at its last frame)."""
    gaps: list[list[float]] = []
    start: float | None = None
    for t, ok in zip(frame_t_s.tolist(), locked.tolist(), strict=True):
        if not ok and start is None:
            start = t
        elif ok and start is not None:
            gaps.append([start, t - start])
            start = None
    if start is not None:
        gaps.append([start, float(frame_t_s[-1]) - start])
    gaps.sort(key=lambda gap: -gap[1])
    return [[round(a, 3), round(b, 3)] for a, b in gaps[:most]]


def build_report(trace: RunTrace) -> dict[str, Any]:
    """The ``--report`` JSON object of issue 7 (JSON-safe: missing figures are None)."""
    frame_t = np.asarray(trace.frame_t_s, dtype=float)
    locked = np.asarray(trace.frame_locked, dtype=bool)
    # Lock is the visual servo's: the gimbal confirmed on the landmark (TRACK), not a first glimpse
    # of it while the gimbal still slews. Without mode information, the first detection.
    first_seen = float(frame_t[np.argmax(locked)]) if locked.any() else math.inf
    first_lock = trace.first_track_t_s if trace.first_track_t_s is not None else first_seen
    after_lock = frame_t >= first_lock
    lock_fraction = float(np.mean(locked[after_lock])) if after_lock.any() else 0.0
    if frame_t.size >= 2 and frame_t[-1] > frame_t[0]:
        frame_rate = (frame_t.size - 1) / float(frame_t[-1] - frame_t[0])
    else:
        frame_rate = 0.0

    use = np.asarray(trace.fix_t_s, dtype=float) >= first_lock
    err_n = (np.asarray(trace.fix_north_m) - np.asarray(trace.truth_fix_north_m))[use]
    err_e = (np.asarray(trace.fix_east_m) - np.asarray(trace.truth_fix_east_m))[use]
    radius = np.hypot(err_n, err_e)
    cov = np.asarray(trace.fix_cov_ne_m2, dtype=float).reshape(-1, 2, 2)[use]
    sigma = np.sqrt(np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0.0, None))
    nees = _nees(np.column_stack([err_n, err_e]), cov)

    latency = np.asarray(trace.latency_ms, dtype=float)
    latency = latency[np.isfinite(latency)]
    north = summary_stats(np.abs(err_n))
    east = summary_stats(np.abs(err_e))
    # The absolute offsets' RMSE equals the signed offsets' RMSE: nothing to correct.
    report: dict[str, Any] = {
        "scenario": trace.scenario,
        "seed": int(trace.seed),
        "duration_s": _num(trace.duration_s),
        "fixes": int(radius.size),
        "lock_fraction": _num(lock_fraction),
        "first_detection_s": _num(first_seen),
        "first_lock_s": _num(first_lock),
        "frame_rate_hz": _num(frame_rate),
        "latency_ms": {
            "p50": _num(np.percentile(latency, 50.0)) if latency.size else None,
            "p99": _num(np.percentile(latency, 99.0)) if latency.size else None,
        },
        "offset_north_m": north,
        "offset_east_m": east,
        "error_radius_m": summary_stats(radius),
        "predicted_sigma_m": _num(np.mean(sigma)) if sigma.size else None,
        "nees_mean": _num(np.mean(nees)) if nees.size else None,
        # The covariance's honesty fix by fix: the worst error over the 1-sigma radius it claimed.
        "worst_error_over_sigma": _num(np.max(radius[ok] / sigma[ok])) if (ok := sigma > 0.0).any() else None,
        "engaged_intervals_s": engaged_intervals(trace.engaged_t_s, trace.engaged, trace.duration_s),
        "lock_gaps_s": lock_gaps(frame_t[after_lock], locked[after_lock]),
    }
    if trace.servo_step_t_s is not None:
        result = servo_step_metrics(
            trace.servo_t_s,
            trace.servo_error_px,
            trace.servo_step_t_s,
            trace.servo_tolerance_px,
            step_px=trace.servo_step_px,
            window_s=trace.servo_window_s,
        )
        report["servo"] = {
            "measured": result.measured,
            "reason": result.reason,
            "settle_s": result.settle_s,
            "overshoot": None if result.overshoot is None else _num(result.overshoot),
            "step_px": _num(result.step_px),
            "seen_px": _num(result.seen_px),
            "hover_px": None if result.hover_px is None else _num(result.hover_px),
            "tolerance_px": _num(trace.servo_tolerance_px),
        }
    return report


def _nees(err: FloatArray, cov: FloatArray) -> FloatArray:
    """Normalised estimation error squared e^T P^-1 e per fix; fixes with a singular P are left out."""
    if err.shape[0] == 0:
        return np.empty(0)
    det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
    ok = np.isfinite(det) & (det > 0.0) & np.all(np.isfinite(err), axis=1)
    e, p, d = err[ok], cov[ok], det[ok]
    # 2x2 inverse written out: [[d, -b], [-c, a]] / det.
    return (p[:, 1, 1] * e[:, 0] ** 2 - (p[:, 0, 1] + p[:, 1, 0]) * e[:, 0] * e[:, 1] + p[:, 0, 0] * e[:, 1] ** 2) / d


def _fmt_m(x: float | None) -> str:
    return "    n/a" if x is None else f"{x:7.3f}"


def format_report(report: dict[str, Any], *, command: str = "sim") -> str:
    """The report as text, laid out like the paper's Table 2, the paper's figures beside it."""
    lines = [
        f"pbvs-companion {command}: {report['scenario']}, seed {report['seed']}, "
        f"{report['duration_s']:.1f} s, {report['fixes']} fixes after first lock",
        "",
        f"{'':10s} {'north':>9s} {'east':>9s} {'error':>9s} | {'paper:':>7s} {'field':>7s} {'sim':>7s}",
        f"{'(m)':10s} {'offset':>9s} {'offset':>9s} {'radius':>9s} | {'':7s} {'radius':>7s} {'radius':>7s}",
    ]
    for key in STAT_KEYS:
        lines.append(
            f"{_ROW_LABELS[key]:10s} {_fmt_m(report['offset_north_m'][key]):>9s} "
            f"{_fmt_m(report['offset_east_m'][key]):>9s} {_fmt_m(report['error_radius_m'][key]):>9s} | "
            f"{'':7s} {PAPER_FIELD_ERROR_RADIUS_M[key]:7.3f} {PAPER_SIM_ERROR_RADIUS_M[key]:7.3f}"
        )
    lat = report["latency_ms"]
    lat_text = "n/a" if lat["p50"] is None else f"p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms (exposure to FC)"
    sigma = report["predicted_sigma_m"]
    nees = report["nees_mean"]
    lines += [
        "",
        f"lock fraction   {report['lock_fraction']:.4f}   (frames with the landmark found, after the servo "
        f"first locked at {report['first_lock_s'] if report['first_lock_s'] is not None else float('nan'):.1f} s)",
        f"frame rate      {report['frame_rate_hz']:.1f} Hz   (paper: 15.4 fps)",
        f"latency         {lat_text}   (paper: 300 ms link)",
        f"predicted 1σ    {'n/a' if sigma is None else f'{sigma:.3f} m'} (filter's mean radius; "
        f"NEES mean {'n/a' if nees is None else f'{nees:.2f}'}, ideal 2)",
        "engaged         " + (", ".join(f"{a:.1f}-{b:.1f} s" for a, b in report["engaged_intervals_s"]) or "never"),
    ]
    if "servo" in report:
        servo = report["servo"]
        if not servo.get("measured", True):
            lines.append(f"servo step      no step measured: {servo['reason']}")
        else:
            settle = "never" if servo["settle_s"] is None else f"{servo['settle_s']:.3f} s"
            lines.append(
                f"servo step      settles in {settle} (to {servo['tolerance_px']:g} px), overshoot "
                f"{servo['overshoot']:.1%} of {servo['step_px']:.0f} px (seen {servo['seen_px']:.0f} px)   "
                "(paper: 0.5 s)"
            )
    return "\n".join(lines)


__all__ = [
    "PAPER_FIELD_ERROR_RADIUS_M",
    "PAPER_SIM_ERROR_RADIUS_M",
    "SERVO_MAX_GAP_S",
    "STAT_KEYS",
    "RunTrace",
    "ServoStepResult",
    "build_report",
    "engaged_intervals",
    "estimates_ne_m",
    "format_report",
    "servo_step_metrics",
    "summary_stats",
]
