"""The camera-to-IMU time offset, from the landmark's image motion against the gyro (docs/time-offset.md).

Between two detections the landmark's image moves by the camera's rotation (the gyro, integrated
over the interval) plus the slow drift the vehicle's motion adds to the line of sight. Shifting
the frame times by the right offset makes the first explain the image motion best, the way Kalibr
finds a camera-IMU time shift; the drift is removed as a constant image velocity per window.
Pairs with a false detection (a template match found where a wrong prediction looked) fit no
offset and are dropped first, by least median of squares, before the least squares.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.model.camera import Intrinsics, normalize_pixel

FloatArray = NDArray[np.float64]

_NS = 1e9


@dataclass(frozen=True, slots=True)
class TimeOffsetSettings:
    """How the offset is searched: the range and step of the grid, the pairs and windows used."""

    search_s: float = 0.100
    coarse_step_s: float = 0.002
    step_s: float = 0.00025
    max_pair_gap_s: float = 0.2
    window_s: float = 1.0
    # Few pairs are enough where the gimbal turns fast (26 gave 0.07 ms): the 1-sigma is what
    # refuses a record, these only keep the bootstrap over windows meaningful.
    min_pairs: int = 20
    min_windows: int = 5
    bootstrap_draws: int = 300
    # The IMU's own time base, which no record reveals: its host stamps are the clock sync's map
    # of the MCU's, late by the link's least delay and by how that map wanders (docs/time-offset.md).
    imu_stamp_sigma_s: float = 0.00015
    max_sigma_s: float = 0.010
    # A pair is a false detection where its residual is beyond this many 1-sigmas of a 2-D
    # Gaussian, sqrt(chi2_2(1 - 1e-6)): the noise would give it once in a million pairs. At
    # sqrt(chi2_2(0.999)) the frames' jitter's heavy tail was dropped too, and the 1-sigma became
    # too confident (docs/time-offset.md).
    outlier_sigmas: float = 5.257
    seed: int = 0


@dataclass(frozen=True, slots=True)
class TimeOffset:
    """``offset_s`` is what to add to the frame times (``latency_ms`` less by as much) to match the IMU.

    ``sigma_s`` is the larger of the curvature's and the window bootstrap's 1-sigma, with the IMU
    time base's (``TimeOffsetSettings.imu_stamp_sigma_s``) added in quadrature;
    ``residual_px`` the RMS image-motion residual at the offset, ``rate_rms_rad_s`` how much the
    camera turned (what makes the offset observable); ``pairs`` are those used, ``outliers`` the
    pairs dropped as false detections.
    """

    offset_s: float
    sigma_s: float
    sigma_curvature_s: float
    sigma_bootstrap_s: float
    pairs: int
    windows: int
    residual_px: float
    rate_rms_rad_s: float
    outliers: int = 0


def _exp_so3(rotation_vectors: FloatArray) -> FloatArray:
    """Rodrigues' formula for many rotation vectors at once: shape (n, 3) -> (n, 3, 3)."""
    angle = np.linalg.norm(rotation_vectors, axis=1)
    small = angle < 1e-9
    safe = np.where(small, 1.0, angle)
    k = rotation_vectors / safe[:, None]
    K = np.zeros((angle.size, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    sin = np.where(small, 0.0, np.sin(angle))[:, None, None]
    one_minus_cos = np.where(small, 0.0, 1.0 - np.cos(angle))[:, None, None]
    return np.eye(3) + sin * K + one_minus_cos * (K @ K)


class _GyroAttitude:
    """The camera's attitude relative to the first IMU sample, integrated from the gyro, at any time
    inside the record. The rate is taken as linear between samples: holding each sample's rate
    instead would delay the attitude by half a sample period, and that delay would be reported as
    camera latency."""

    def __init__(self, imu_t_s: FloatArray, gyro_rad_s: FloatArray) -> None:
        self.t_s = imu_t_s
        self.gyro = gyro_rad_s
        self.rate_slope = np.diff(gyro_rad_s, axis=0) / np.diff(imu_t_s)[:, None]
        steps = _exp_so3(0.5 * (gyro_rad_s[:-1] + gyro_rad_s[1:]) * np.diff(imu_t_s)[:, None])
        self.R = np.empty((imu_t_s.size, 3, 3))
        self.R[0] = np.eye(3)
        for i, step in enumerate(steps):
            self.R[i + 1] = self.R[i] @ step

    def at(self, t_s: FloatArray) -> FloatArray:
        i = np.clip(np.searchsorted(self.t_s, t_s, side="right") - 1, 0, self.t_s.size - 2)
        tau = (t_s - self.t_s[i])[:, None]
        return self.R[i] @ _exp_so3(self.gyro[i] * tau + 0.5 * self.rate_slope[i] * tau * tau)

    def rate(self, t_s: FloatArray) -> FloatArray:
        return np.column_stack([np.interp(t_s, self.t_s, self.gyro[:, i]) for i in range(3)])


@dataclass(frozen=True, slots=True)
class _Pairs:
    t0_s: FloatArray
    t1_s: FloatArray
    bearing0: FloatArray  # (n, 3): the first detection's ray, camera frame
    moved_px: FloatArray  # (n, 2): measured displacement of the undistorted image point
    focal_px: FloatArray  # (2,)
    window: NDArray[np.int64]


def _pairs(det_t_s: FloatArray, center_px: FloatArray, intrinsics: Intrinsics, settings: TimeOffsetSettings) -> _Pairs:
    order = np.argsort(det_t_s, kind="stable")
    t_s, px = det_t_s[order], center_px[order]
    norm = np.array([normalize_pixel(float(u), float(v), intrinsics) for u, v in px]).reshape(-1, 2)
    gap = np.diff(t_s)
    i0 = np.nonzero((gap > 0.0) & (gap <= settings.max_pair_gap_s))[0]
    focal_px = np.array([intrinsics.fx_px, intrinsics.fy_px])
    bearing0 = np.column_stack([norm[i0], np.ones(i0.size)])
    window = np.floor((t_s[i0] - t_s[0]) / settings.window_s).astype(np.int64)
    return _Pairs(t_s[i0], t_s[i0 + 1], bearing0, (norm[i0 + 1] - norm[i0]) * focal_px, focal_px, window)


def _subset(pairs: _Pairs, keep: NDArray[np.bool_]) -> _Pairs:
    return _Pairs(
        pairs.t0_s[keep],
        pairs.t1_s[keep],
        pairs.bearing0[keep],
        pairs.moved_px[keep],
        pairs.focal_px,
        pairs.window[keep],
    )


class _Residuals:
    """Per pair: the measured image motion less the gyro's at an offset, before the window's
    drift is removed; kept per offset, as the grids are searched again over subsets of the pairs.

    A fixed point's ray turns by the inverse of the camera's rotation between the two frames:
    b1 = (R0^T R1)^T b0, exact for any rotation (the vehicle's own motion is the window's drift).
    """

    def __init__(self, pairs: _Pairs, attitude: _GyroAttitude) -> None:
        self.pairs, self.attitude = pairs, attitude
        self._cache: dict[int, FloatArray] = {}

    def __call__(self, offset_s: float) -> FloatArray:
        key = round(offset_s * _NS)
        if key not in self._cache:
            pairs = self.pairs
            R0, R1 = self.attitude.at(pairs.t0_s + offset_s), self.attitude.at(pairs.t1_s + offset_s)
            relative = np.einsum("nji,njk->nik", R1, R0)  # R1^T R0
            b1 = np.einsum("nij,nj->ni", relative, pairs.bearing0)
            predicted = (b1[:, :2] / b1[:, 2:3] - pairs.bearing0[:, :2]) * pairs.focal_px
            self._cache[key] = pairs.moved_px - predicted
        return self._cache[key]

    def jitter_speed2(self, offset_s: float) -> FloatArray:
        """Per pair: the sum of the squared image speeds (px/s) the gyro gives its two frames, what
        turns their time jitter into residual (a ray b in the camera frame turns at -omega x b)."""
        pairs, total = self.pairs, np.zeros(self.pairs.t0_s.size)
        x1 = pairs.bearing0[:, :2] + pairs.moved_px / pairs.focal_px
        for t_s, ray in ((pairs.t0_s, pairs.bearing0), (pairs.t1_s, np.column_stack([x1, np.ones(x1.shape[0])]))):
            turn = -np.cross(self.attitude.rate(t_s + offset_s), ray)
            total += np.sum(((turn[:, :2] - ray[:, :2] * turn[:, 2:3]) * pairs.focal_px) ** 2, axis=1)
        return total


def _detrended(pairs: _Pairs, residual: FloatArray, keep: NDArray[np.bool_] | None = None) -> FloatArray:
    """The residuals less their window's constant image velocity, fitted by least squares to ``keep``."""
    dt = pairs.t1_s - pairs.t0_s
    n_windows = int(pairs.window.max()) + 1
    window = pairs.window if keep is None else pairs.window[keep]
    fit_r, fit_dt = (residual, dt) if keep is None else (residual[keep], dt[keep])
    sum_dt = np.bincount(window, weights=fit_dt, minlength=n_windows)
    velocity = np.column_stack([np.bincount(window, weights=fit_r[:, i], minlength=n_windows) for i in range(2)])
    velocity /= np.maximum(sum_dt, 1e-12)[:, None]
    return residual - velocity[pairs.window] * dt[:, None]


def _window_costs(pairs: _Pairs, residual: FloatArray) -> FloatArray:
    """Per window: the squared residual after its constant image velocity is removed."""
    detrended = _detrended(pairs, residual)
    return np.bincount(pairs.window, weights=np.sum(detrended**2, axis=1), minlength=int(pairs.window.max()) + 1)


def _grouped_median(values: FloatArray, groups: NDArray[np.int64]) -> FloatArray:
    """The median of ``values`` in each group 0..max(groups), NaN where a group is empty."""
    order = np.lexsort((values, groups))
    counts = np.bincount(groups)
    starts = np.cumsum(counts) - counts
    ranked = values[order]
    low, high = starts + (counts - 1) // 2, starts + counts // 2
    return np.where(
        counts > 0, 0.5 * (ranked[np.minimum(low, values.size - 1)] + ranked[np.minimum(high, values.size - 1)]), np.nan
    )


def _robust_residuals_px(pairs: _Pairs, residual: FloatArray) -> tuple[FloatArray, float]:
    """Per pair: the residual's length after its window's median drift, and the median of those
    lengths over the pairs that share a window (a lone pair fits its drift exactly). A false
    detection moves neither: the least squares' mean drift and sum of squares it would."""
    dt = (pairs.t1_s - pairs.t0_s)[:, None]
    velocity = np.column_stack([_grouped_median(residual[:, i] / dt[:, 0], pairs.window) for i in range(2)])
    length = np.linalg.norm(residual - velocity[pairs.window] * dt, axis=1)
    shared = np.bincount(pairs.window)[pairs.window] >= 2
    return length, float(np.median(length[shared])) if np.any(shared) else 0.0


def _consistent(
    pairs: _Pairs,
    residual: FloatArray,
    speed2: FloatArray,
    inlier: NDArray[np.bool_] | None,
    settings: TimeOffsetSettings,
) -> NDArray[np.bool_]:
    """The pairs whose ``residual`` at an offset is within ``settings.outlier_sigmas`` of its 1-sigma.

    A pair's residual is the detections' pixel noise plus the frames' time jitter times the
    image's speed at its two frames (``speed2``, the sum of their squares), so its per-axis
    variance is taken as ``a + b speed2``, fitted to the pairs held consistent, again until they
    stop changing. ``inlier=None``: the drift is each window's
    median and the pairs first held consistent those within the median residual's 1-sigmas (a 2-D
    Gaussian's median length is sqrt(2 ln 2) of its 1-sigma); otherwise the drift is the least
    squares' over ``inlier``, and those are held consistent first.
    """
    if inlier is None:
        length, median = _robust_residuals_px(pairs, residual)
        keep = length <= settings.outlier_sigmas * median / np.sqrt(2.0 * np.log(2.0))
    else:
        length = np.linalg.norm(_detrended(pairs, residual, inlier), axis=1)
        keep = inlier
    # A lone pair in its window fits its drift exactly: it says nothing of the noise.
    shared = np.bincount(pairs.window)[pairs.window] >= 2
    for _ in range(10):
        fit = keep & shared
        if np.count_nonzero(fit) < 3:
            return keep
        design = np.column_stack([np.ones(np.count_nonzero(fit)), speed2[fit]])
        a, b = np.linalg.lstsq(design, 0.5 * length[fit] ** 2, rcond=None)[0]
        if b < 0.0:
            a, b = float(np.mean(0.5 * length[fit] ** 2)), 0.0
        variance = np.maximum(a, 1e-12) + b * speed2
        again = length**2 <= settings.outlier_sigmas**2 * variance
        if np.array_equal(again, keep):
            break
        keep = again
    return keep


def _parabola_minimum(offsets_s: FloatArray, costs: FloatArray) -> tuple[float, float]:
    """Vertex and second derivative of the parabola through the grid minimum and its neighbours."""
    i = int(np.argmin(costs))
    if i == 0 or i == costs.size - 1:
        return float(offsets_s[i]), 0.0
    h = float(offsets_s[1] - offsets_s[0])
    c_m, c_0, c_p = costs[i - 1], costs[i], costs[i + 1]
    curvature = (c_p - 2.0 * c_0 + c_m) / (h * h)
    if curvature <= 0.0:
        return float(offsets_s[i]), 0.0
    return float(offsets_s[i] - h * (c_p - c_m) / (2.0 * (c_p - 2.0 * c_0 + c_m))), float(curvature)


def estimate_time_offset(
    det_t_ns: Sequence[int],
    center_px: Sequence[Sequence[float]],
    imu_t_ns: Sequence[int],
    gyro_rad_s: Sequence[Sequence[float]],
    intrinsics: Intrinsics,
    settings: TimeOffsetSettings = TimeOffsetSettings(),
) -> TimeOffset:
    """The offset to add to the frame times so the gyro explains the landmark's image motion.

    Raises InputError where the data cannot tell it: too few detection pairs inside the IMU's
    time span or consistent with the gyro at one offset, a minimum at the edge of the search, or
    a 1-sigma over ``settings.max_sigma_s`` (the gimbal did not turn enough).
    """
    imu_t_s = (np.asarray(imu_t_ns, dtype=np.int64) - int(imu_t_ns[0])) / _NS if len(imu_t_ns) else np.zeros(0)
    if imu_t_s.size < 2 or np.any(np.diff(imu_t_s) <= 0.0):
        raise InputError("the gimbal IMU samples are missing or not in time order")
    det_t_s = (np.asarray(det_t_ns, dtype=np.int64) - int(imu_t_ns[0])) / _NS
    inside = (det_t_s - settings.search_s >= imu_t_s[0]) & (det_t_s + settings.search_s <= imu_t_s[-1])
    pairs = _pairs(det_t_s[inside], np.asarray(center_px, dtype=float).reshape(-1, 2)[inside], intrinsics, settings)
    if pairs.t0_s.size < settings.min_pairs:
        raise InputError(
            f"{pairs.t0_s.size} pairs of consecutive detections within the IMU record, "
            f"need {settings.min_pairs} (record longer, with the landmark tracked)"
        )
    gyro = np.asarray(gyro_rad_s, dtype=float).reshape(-1, 3)
    attitude = _GyroAttitude(imu_t_s, gyro)
    coarse_s = np.arange(-settings.search_s, settings.search_s + settings.coarse_step_s / 2, settings.coarse_step_s)
    # Least median of squares first (Rousseeuw): a false detection's pair, hundreds of pixels off at
    # the true offset, would pull the least squares to a wrong offset it calls certain. Then least
    # squares over the pairs consistent with it, their set taken again at each new offset.
    residuals = _Residuals(pairs, attitude)
    least_median_s = coarse_s[int(np.argmin([_robust_residuals_px(pairs, residuals(float(d)))[1] for d in coarse_s]))]
    inlier = _consistent(
        pairs, residuals(float(least_median_s)), residuals.jitter_speed2(float(least_median_s)), None, settings
    )
    for _ in range(4):
        used = _subset(pairs, inlier)
        if used.t0_s.size < settings.min_pairs:
            raise InputError(
                f"{used.t0_s.size} pairs of consecutive detections agree with the gyro at one offset "
                f"({pairs.t0_s.size - used.t0_s.size} of {pairs.t0_s.size} do not: false detections), "
                f"need {settings.min_pairs}"
            )
        offsets_s, window_costs, coarse = _least_squares(
            used, lambda d, keep=inlier: residuals(d)[keep], coarse_s, settings
        )
        offset_s = _parabola_minimum(offsets_s, window_costs.sum(axis=1))[0]
        again = _consistent(pairs, residuals(offset_s), residuals.jitter_speed2(offset_s), inlier, settings)
        if np.array_equal(again, inlier):
            break
        inlier = again
    return _result(used, offsets_s, window_costs, coarse, imu_t_s, gyro, settings, pairs.t0_s.size - used.t0_s.size)


def _least_squares(
    pairs: _Pairs, residuals: Callable[[float], FloatArray], coarse_s: FloatArray, settings: TimeOffsetSettings
) -> tuple[FloatArray, FloatArray, tuple[FloatArray, FloatArray]]:
    """The fine grid's offsets and window costs around the coarse grid's least squares, and the coarse grid's."""
    coarse = np.stack([_window_costs(pairs, residuals(float(d))) for d in coarse_s])  # (grid, windows)
    best = int(np.argmin(coarse.sum(axis=1)))
    if best in (0, coarse_s.size - 1):
        raise InputError(
            f"the best offset is at the edge of the +-{settings.search_s * 1e3:g} ms search: "
            "the latency is off by more than the search, or no gimbal motion tells it"
        )
    half_width_s = 2.0 * settings.coarse_step_s
    offsets_s = coarse_s[best] + np.arange(-half_width_s, half_width_s + settings.step_s / 2, settings.step_s)
    window_costs = np.stack([_window_costs(pairs, residuals(float(d))) for d in offsets_s])  # (grid, windows)
    return offsets_s, window_costs, (coarse_s, coarse)


def _result(
    pairs: _Pairs,
    offsets_s: FloatArray,
    window_costs: FloatArray,
    coarse: tuple[FloatArray, FloatArray],
    imu_t_s: FloatArray,
    gyro: FloatArray,
    settings: TimeOffsetSettings,
    outliers: int,
) -> TimeOffset:
    costs = window_costs.sum(axis=1)
    offset_s, curvature = _parabola_minimum(offsets_s, costs)
    if curvature == 0.0:
        raise InputError(
            "the offset is undetermined: the image motion does not depend on it (no gimbal motion to tell it)"
        )
    n_residuals = 2 * pairs.t0_s.size
    n_parameters = 1 + 2 * window_costs.shape[1]
    variance_px2 = float(costs.min()) / max(1, n_residuals - n_parameters)
    # J = sum r^2 near its minimum: var(offset) = s^2 / sum (dr/d offset)^2 = 2 s^2 / J''.
    sigma_curvature = float(np.sqrt(2.0 * variance_px2 / curvature))
    # Over the whole search: a spread wider than the fine grid must not be clipped to it.
    sigma_bootstrap = _bootstrap_sigma(*coarse, settings)
    sigma = float(np.hypot(max(sigma_curvature, sigma_bootstrap), settings.imu_stamp_sigma_s))
    windows = int(np.count_nonzero(window_costs[0] > 0.0))  # with two pairs or more: the others fit exactly
    if windows < settings.min_windows:
        raise InputError(
            f"the detection pairs fall in {windows} windows of {settings.window_s:g} s with two or more, "
            f"need {settings.min_windows} (record longer, with the landmark tracked)"
        )
    if not sigma <= settings.max_sigma_s:
        raise InputError(
            f"the offset {offset_s * 1e3:.1f} ms is uncertain by {sigma * 1e3:.1f} ms "
            f"(more than {settings.max_sigma_s * 1e3:g} ms): the gimbal did not turn enough in the record"
        )
    span = (imu_t_s >= pairs.t0_s[0]) & (imu_t_s <= pairs.t1_s[-1])
    return TimeOffset(
        offset_s=offset_s,
        sigma_s=sigma,
        sigma_curvature_s=sigma_curvature,
        sigma_bootstrap_s=sigma_bootstrap,
        pairs=int(pairs.t0_s.size),
        windows=windows,
        residual_px=float(np.sqrt(costs.min() / pairs.t0_s.size)),
        rate_rms_rad_s=float(np.sqrt(np.mean(np.sum(gyro[span] ** 2, axis=1)))) if np.any(span) else 0.0,
        outliers=outliers,
    )


def _bootstrap_sigma(offsets_s: FloatArray, window_costs: FloatArray, settings: TimeOffsetSettings) -> float:
    """1-sigma of the offset over windows drawn with replacement: honest where residuals are
    correlated within a window (a shared drift, a frame's time error shared by two pairs)."""
    rng = np.random.default_rng(settings.seed)
    n_windows = window_costs.shape[1]
    draws = rng.integers(0, n_windows, size=(settings.bootstrap_draws, n_windows))
    counts = np.stack([np.bincount(d, minlength=n_windows) for d in draws]).astype(float)
    estimates = [_parabola_minimum(offsets_s, window_costs @ c)[0] for c in counts]
    return float(np.std(estimates, ddof=1))
