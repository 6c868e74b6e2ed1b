"""Which landmark of the map to look at: the one that gives the best fix, now and a little ahead.

Per frame, from the position estimate, its covariance and velocity: each landmark's expected fix
1-sigma (the geometry of ``model.locate``: azimuth, tilt, height and pixel errors at its range and
view angle), at the position now and ``lookahead_s`` along the direction of travel. A landmark
that will be out of reach by then costs more, so the choice moves to the next one while the
current one is still in view; a candidate must be ``hysteresis`` better to take over, and a
choice is held ``min_dwell_s`` at least, so that it does not flap between two
(:class:`~pbvs_companion.config.control.LandmarkChoiceConfig`; docs/estimation.md, "Which landmark").
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.control import LandmarkChoiceConfig
from pbvs_companion.config.site import LandmarkConfig
from pbvs_companion.control.pointing import expected_landmark_px
from pbvs_companion.messages import PositionEstimate, VehicleVelocity
from pbvs_companion.model.camera import Intrinsics, normalize_pixel
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic

_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Choice:
    """The chosen landmark (index into the map and its id), its expected fix 1-sigma, and whether it changed."""

    index: int
    marker_id: int | None
    sigma_m: float
    changed: bool


class LandmarkChooser:
    """Chooses among ``landmarks`` (the map, landmark 0 the frame's origin); counts handovers.

    ``initial`` is the index looked at before the first choice (None: nothing yet); ``config``
    (None: the defaults) the error model, look-ahead and hysteresis."""

    def __init__(
        self,
        landmarks: Sequence[LandmarkConfig],
        fx_px: float,
        initial: int | None = None,
        config: LandmarkChoiceConfig | None = None,
    ) -> None:
        ref = landmarks[0]
        self.config = config = config or LandmarkChoiceConfig()
        self._sigma_azimuth_rad = math.radians(config.sigma_azimuth_deg)
        self._sigma_tilt_rad = math.radians(config.sigma_tilt_deg)
        self._max_off_nadir_rad = math.radians(config.max_off_nadir_deg)
        self.landmarks = tuple(landmarks)
        self.fx_px = fx_px
        ne = [local_ne_m(ref.lat_deg, ref.lon_deg, lm.lat_deg, lm.lon_deg) for lm in landmarks]
        self.ne_m = np.array(ne, dtype=float).reshape(-1, 2)
        self.up_m = np.array([lm.alt_m - ref.alt_m for lm in landmarks])
        self.size_m = np.array([lm.size_m for lm in landmarks])
        self.ids = [lm.marker_id for lm in landmarks]
        # ``initial``: the landmark looked at before any choice (the daemon starts on landmark 0).
        self.current: int | None = initial
        self.handovers = 0
        self.used: set[int | None] = set() if initial is None else {self.ids[initial]}
        self._since_ns = 0

    def sigmas_m(self, position_ne_m: NDArray[np.float64], height_m: float) -> NDArray[np.float64]:
        """Each landmark's expected fix 1-sigma from ``position_ne_m`` at ``height_m`` above landmark 0's
        plane; infinite where it cannot be seen well enough to detect."""
        cfg = self.config
        d_ne = self.ne_m - position_ne_m
        d = np.hypot(d_ne[:, 0], d_ne[:, 1])
        h = height_m - self.up_m
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = d * d + h * h
            r = np.sqrt(r2)
            cos_nadir = h / r
            side_px = self.fx_px * self.size_m / r * np.sqrt(np.clip(cos_nadir, 0.0, 1.0))
            per_tilt = r2 / h  # metres on the ground per radian of tilt
            var = (
                (d * self._sigma_azimuth_rad) ** 2
                + (per_tilt * self._sigma_tilt_rad) ** 2
                + (d / h * cfg.sigma_height_m) ** 2
                + (per_tilt * cfg.sigma_pixel_px / self.fx_px) ** 2
            )
            sigma = np.sqrt(var)
        visible = (h > cfg.min_height_m) & (np.arctan2(d, h) <= self._max_off_nadir_rad) & (side_px >= cfg.min_side_px)
        return np.where(visible, sigma, np.inf)

    def costs(
        self, position_ne_m: NDArray[np.float64], height_m: float, velocity_ne_m_s: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The choice's cost per landmark: the worse of now and the look-ahead (inf: not visible now)."""
        now = self.sigmas_m(position_ne_m, height_m)
        ahead = self.sigmas_m(position_ne_m + velocity_ne_m_s * self.config.lookahead_s, height_m)
        return np.where(np.isfinite(ahead), np.maximum(now, ahead), self.config.losing_penalty * now)

    def choose(
        self,
        t_ns: int,
        position_ne_m: NDArray[np.float64],
        height_m: float,
        velocity_ne_m_s: NDArray[np.float64] | None = None,
        sigma_position_m: float = 0.0,
        excluded: Iterable[int | None] = (),
    ) -> Choice | None:
        """The landmark to look at from ``position_ne_m`` (metres from landmark 0) at ``height_m``; None if none.

        ``sigma_position_m`` widens every landmark's error by the position's own (it is where the
        gimbal points); ``excluded`` are ids never to choose (refused for good by the gate).
        """
        velocity = np.zeros(2) if velocity_ne_m_s is None else np.asarray(velocity_ne_m_s, dtype=float)[:2]
        cost = self.costs(np.asarray(position_ne_m, dtype=float), height_m, velocity)
        cost = np.hypot(cost, sigma_position_m)
        for marker_id in excluded:
            if marker_id in self.ids:
                cost[self.ids.index(marker_id)] = np.inf
        best = int(np.argmin(cost))
        if not math.isfinite(float(cost[best])):
            return None
        current = self.current
        if current is not None and current != best and math.isfinite(float(cost[current])):
            dwelt = (t_ns - self._since_ns) / _NS >= self.config.min_dwell_s
            if not dwelt or cost[best] > (1.0 - self.config.hysteresis) * cost[current]:
                best = current
        changed = best != current
        if changed:
            if current is not None:
                self.handovers += 1
            self.current = best
            self._since_ns = t_ns
            self.used.add(self.ids[best])
        return Choice(best, self.ids[best], float(cost[best]), changed)


def choose_from(
    chooser: LandmarkChooser,
    t_ns: int,
    position: tuple[float, float, float],
    height_m: float,
    estimate: PositionEstimate | None,
    excluded: Iterable[int | None] = (),
) -> Choice | None:
    """:meth:`LandmarkChooser.choose` from a pointing position (lat, lon, alt) and the newest
    estimate's velocity and covariance (none: standing still, exactly where ``position`` says)."""
    ref = chooser.landmarks[0]
    ne = np.array(local_ne_m(ref.lat_deg, ref.lon_deg, position[0], position[1]))
    velocity = sigma = None
    if estimate is not None:
        velocity = np.array(estimate.vel_ned_m_s[:2])
        sigma = math.sqrt(max(0.0, estimate.cov_ne_m2[0] + estimate.cov_ne_m2[3]))
    return chooser.choose(t_ns, ne, height_m, velocity, sigma or 0.0, excluded)


def companions_in_view(
    chooser: LandmarkChooser,
    position: tuple[float, float, float],
    height_m: float,
    R_nc: NDArray[np.float64],
    intrinsics: Intrinsics,
    image_size_px: tuple[int, int],
    excluded: Iterable[int | None] = (),
) -> list[tuple[float, float, float]]:
    """Every landmark but the one looked at that should be in this frame and big enough to detect,
    as ``(u_px, v_px, side_px)``: the tracker looks for them too (a resection, a handover)."""
    ref = chooser.landmarks[0]
    ne = np.array(local_ne_m(ref.lat_deg, ref.lon_deg, position[0], position[1]))
    visible = np.isfinite(chooser.sigmas_m(ne, height_m))
    out = []
    skip = set(excluded)
    for k in np.flatnonzero(visible):
        lm = chooser.landmarks[int(k)]
        if int(k) == chooser.current or lm.marker_id in skip:
            continue
        px = expected_landmark_px(position, R_nc, (lm.lat_deg, lm.lon_deg, lm.alt_m), intrinsics, image_size_px)
        if px is None:
            continue
        d = float(np.hypot(*(chooser.ne_m[k] - ne)))
        h = height_m - float(chooser.up_m[k])
        r = math.hypot(d, h)
        out.append((px[0], px[1], chooser.fx_px * float(chooser.size_m[k]) / r * math.sqrt(max(h, 0.0) / r)))
    return out


def seen_azimuth_correction_rad(
    position: tuple[float, float, float],
    landmark: tuple[float, float, float],
    R_nc: NDArray[np.float64],
    center_px: tuple[float, float],
    intrinsics: Intrinsics,
) -> float | None:
    """The turn about the vertical that puts the landmark where it was seen (``center_px`` through
    ``R_nc``) in the direction ``position`` says it is: for predicting where the others are, when the
    attitude's azimuth has no reference. None if the landmark is almost straight below."""
    x, y = normalize_pixel(center_px[0], center_px[1], intrinsics)
    ray = R_nc @ np.array([x, y, 1.0])
    north, east = local_ne_m(position[0], position[1], landmark[0], landmark[1])
    if math.hypot(ray[0], ray[1]) < 0.05 * float(np.linalg.norm(ray)) or math.hypot(north, east) < 1.0:
        return None
    return math.remainder(math.atan2(east, north) - math.atan2(ray[1], ray[0]), math.tau)


# Lost along a map, the last estimate carried on with the FC's velocity still says where to look
# for this long (at 0.1 m/s of velocity error, 2 m: within the field of view at 10-20 m).
DEAD_RECKONING_MAX_S = 20.0
_VELOCITY_MAX_AGE_S = 1.0


def dead_reckoned_position(
    now_ns: int, estimate: PositionEstimate | None, velocity: VehicleVelocity | None
) -> tuple[float, float, float] | None:
    """The last estimate moved on by the FC's newest velocity, for pointing only; None if either is too old."""
    if estimate is None or velocity is None:
        return None
    age_s = (now_ns - estimate.t_ns) / _NS
    if not 0.0 <= age_s <= DEAD_RECKONING_MAX_S or (now_ns - velocity.t_ns) / _NS > _VELOCITY_MAX_AGE_S:
        return None
    v_n, v_e, _ = velocity.vel_ned_m_s
    if not math.isfinite(v_n + v_e):
        return None
    lat, lon = offset_ne_to_geodetic(estimate.lat_deg, estimate.lon_deg, v_n * age_s, v_e * age_s)
    return lat, lon, estimate.alt_m


__all__ = [
    "DEAD_RECKONING_MAX_S",
    "Choice",
    "LandmarkChooser",
    "choose_from",
    "companions_in_view",
    "dead_reckoned_position",
    "seen_azimuth_correction_rad",
]
