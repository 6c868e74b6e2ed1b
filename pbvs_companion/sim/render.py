"""The project's one frame renderer: flat landmarks on a textured ground, seen by a pinhole camera.

Pure and deterministic; its world, caches and effects: docs/vision.md, "The renderer".
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.vision.aruco import aruco_dictionary
from pbvs_companion.vision.blur import motion_blur_kernel
from pbvs_companion.vision.camera import PinholeCamera

Array = NDArray[np.float64]

SKY_GRAY = 215
# The paper's camera (1920x1080, HFOV 50 deg, no distortion): the vision tests' and benchmark's default.
PAPER_CAMERA = PinholeCamera(1920, 1080, 2058.9, 2058.9, 959.5, 539.5)
_NOISE_PAD_PX = 64
_MAX_LANDMARK_TEXTURE_PX = 4096


@dataclass(frozen=True, slots=True)
class ArucoLandmark:
    """An ArUco marker lying flat; ``side_m`` is the outer side of its black border."""

    marker_id: int
    side_m: float
    dictionary: str = "4X4_50"
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    margin_modules: float = 1.0  # white quiet zone around the black border, in marker modules
    level_rad: tuple[float, float] = (0.0, 0.0)  # laid off level: a turn about north, east (rad)


@dataclass(frozen=True, slots=True)
class ChessboardLandmark:
    """A chessboard of ``cols`` x ``rows`` squares (top-left black) lying flat, with a white margin."""

    cols: int
    rows: int
    square_m: float
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    margin_squares: float = 1.0
    level_rad: tuple[float, float] = (0.0, 0.0)  # laid off level: a turn about north, east (rad)

    @property
    def inner_corners(self) -> tuple[int, int]:
        """OpenCV's ``patternSize``: inner corners per row and per column."""
        return self.cols - 1, self.rows - 1


Landmark = ArucoLandmark | ChessboardLandmark


@dataclass(frozen=True, slots=True)
class Scene:
    """Landmarks on a textured ground. ``clutter`` adds bright/dark shapes (paths, rocks, roofs)."""

    landmarks: tuple[Landmark, ...] = ()
    ground_seed: int = 0
    ground_extent_m: float = 120.0
    ground_res_m: float = 0.04
    ground_mean: float = 115.0
    ground_contrast: float = 35.0
    clutter: bool = True
    black_level: int = 28
    white_level: int = 222


@dataclass(frozen=True, slots=True)
class LandmarkTruth:
    """Where a landmark is in the raw (distorted) image.

    ``corners_px`` are the marker's (or board's) outer corners in the texture's own order: top-left,
    top-right, bottom-right, bottom-left, as OpenCV's ArUco detector reports them. ``visible`` is
    true when the landmark is in front of the camera and all its corners are inside the image.
    """

    index: int
    marker_id: int | None
    center_px: tuple[float, float]
    corners_px: tuple[tuple[float, float], ...]
    in_front: bool
    visible: bool


@dataclass(frozen=True, slots=True)
class RenderedFrame:
    """One rendered frame: ``gray`` has shape (height, width), dtype uint8."""

    gray: NDArray[np.uint8]
    truths: tuple[LandmarkTruth, ...]

    @property
    def center_px(self) -> tuple[float, float] | None:
        return self.truths[0].center_px if self.truths else None

    @property
    def corners_px(self) -> tuple[tuple[float, float], ...] | None:
        return self.truths[0].corners_px if self.truths else None

    @property
    def visible(self) -> bool:
        return bool(self.truths) and self.truths[0].visible


def plane_to_image_homography(camera: PinholeCamera, R_nc: Array, camera_pos_ned_m: Array) -> Array:
    """H mapping plane points ``(north_m, east_m, 1)`` to ideal (undistorted) homogeneous pixels.

    Camera coordinates ``x_c = R_cn (X - C)`` with ``X = (n, e, 0)``; ``H = K [r1 r2 -R_cn C]``.
    """
    R_cn = np.asarray(R_nc, dtype=np.float64).T
    C = np.asarray(camera_pos_ned_m, dtype=np.float64).reshape(3)
    M = np.column_stack([R_cn[:, 0], R_cn[:, 1], -R_cn @ C])
    return camera.K @ M


def _level_rotation(lm: Landmark) -> Array | None:
    """The turn (about the landmark's centre) of a landmark laid off level, or None for a level one."""
    n, e = lm.level_rad
    angle = math.hypot(n, e)
    if angle == 0.0:
        return None
    k = np.array([n / angle, e / angle, 0.0])
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def landmark_to_image_homography(camera: PinholeCamera, R_nc: Array, camera_pos_ned_m: Array, lm: Landmark) -> Array:
    """:func:`plane_to_image_homography` for the points of ``lm`` as if it lay level, wherever it is laid.

    A landmark laid off level by ``R_l`` about its centre ``c`` puts its level point ``p`` at
    ``R_l (p - c) + c``: ``H = K R_cn [R_l e1, R_l e2, c - R_l c - C]``.
    """
    R_l = _level_rotation(lm)
    if R_l is None:
        return plane_to_image_homography(camera, R_nc, camera_pos_ned_m)
    R_cn = np.asarray(R_nc, dtype=np.float64).T
    C = np.asarray(camera_pos_ned_m, dtype=np.float64).reshape(3)
    c = np.array([lm.north_m, lm.east_m, 0.0])
    return camera.K @ R_cn @ np.column_stack([R_l[:, 0], R_l[:, 1], c - R_l @ c - C])


def _texture_to_plane(
    width_px: int, height_px: int, px_per_m: float, *, north_m: float, east_m: float, yaw_rad: float
) -> Array:
    """Texture pixel ``(col, row, 1)`` (pixel centres at integers) to plane ``(north_m, east_m, 1)``."""
    A = np.array(
        [
            [1.0 / px_per_m, 0.0, (0.5 - width_px / 2.0) / px_per_m],
            [0.0, 1.0 / px_per_m, (0.5 - height_px / 2.0) / px_per_m],
            [0.0, 0.0, 1.0],
        ]
    )
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    # x right -> (-sin, cos) in (n, e); y down-the-texture -> -(cos, sin).
    B = np.array([[-s, -c, north_m], [c, -s, east_m], [0.0, 0.0, 1.0]])
    return B @ A


def _landmark_outline_m(lm: Landmark) -> tuple[float, float]:
    """Half-width and half-height (metres) of the landmark's detectable outline (no margin)."""
    if isinstance(lm, ArucoLandmark):
        return lm.side_m / 2.0, lm.side_m / 2.0
    return lm.cols * lm.square_m / 2.0, lm.rows * lm.square_m / 2.0


def landmark_points_ned(lm: Landmark) -> Array:
    """Centre then the four outline corners (TL, TR, BR, BL) on the plane, shape (5, 3), NED metres."""
    hx, hy = _landmark_outline_m(lm)
    s, c = math.sin(lm.yaw_rad), math.cos(lm.yaw_rad)
    right = np.array([-s, c])
    up = np.array([c, s])
    local = [(0.0, 0.0), (-hx, hy), (hx, hy), (hx, -hy), (-hx, -hy)]  # (x right, y up)
    out = np.zeros((5, 3))
    for k, (x, y) in enumerate(local):
        out[k, :2] = np.array([lm.north_m, lm.east_m]) + x * right + y * up
    R_l = _level_rotation(lm)
    if R_l is not None:  # laid off level: turned about its centre
        out = out[0] + (out - out[0]) @ R_l.T
    return out


def project_ned(camera: PinholeCamera, R_nc: Array, camera_pos_ned_m: Array, pts_ned: Array) -> tuple[Array, Array]:
    """Project NED points, shape (n, 3), to raw pixels (n, 2) and a boolean in-front mask (n,)."""
    R_cn = np.asarray(R_nc, dtype=np.float64).T
    pc = (np.asarray(pts_ned, dtype=np.float64) - np.asarray(camera_pos_ned_m, dtype=np.float64)) @ R_cn.T
    z = pc[:, 2]
    front = z > 1e-6
    zz = np.where(front, z, 1.0)
    ideal = np.stack([camera.fx_px * pc[:, 0] / zz + camera.cx_px, camera.fy_px * pc[:, 1] / zz + camera.cy_px], 1)
    return camera.distort_points(ideal), front


# ---------------------------------------------------------------- textures (cached, deterministic)


@functools.lru_cache(maxsize=4)
def _ground_pyramid(
    seed: int, extent_m: float, res_m: float, mean: float, contrast: float, clutter: bool
) -> tuple[NDArray[np.uint8], ...]:
    size = max(64, round(extent_m / res_m))
    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size), np.float32)
    cells = 4
    total = 0.0
    while cells <= size // 2:
        amp = cells**-0.6
        noise = rng.standard_normal((cells, cells)).astype(np.float32)
        acc += amp * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp * amp
        cells *= 2
    acc *= contrast / math.sqrt(total)
    acc += mean
    if clutter:
        n_shapes = int(size * size * res_m * res_m / 6.0)  # about one shape per 6 m^2
        for _ in range(n_shapes):
            gray = float(rng.uniform(mean - 3.0 * contrast, mean + 3.0 * contrast))
            x, y = rng.uniform(0, size, 2)
            kind = rng.integers(0, 4)
            scale_px = rng.uniform(0.15, 1.5) / res_m
            if kind == 0:  # rectangles (roofs, slabs, boxes): the hard case for square detectors
                rect = (
                    (float(x), float(y)),
                    (float(scale_px), float(scale_px * rng.uniform(0.3, 1.0))),
                    float(rng.uniform(0, 180)),
                )
                pts = cv2.boxPoints(rect)
                cv2.fillConvexPoly(acc, np.round(pts * 16).astype(np.int32), gray, cv2.LINE_AA, 4)
            elif kind == 1:  # rocks, bushes
                axes = (int(scale_px / 2) + 1, int(scale_px * rng.uniform(0.2, 0.5)) + 1)
                cv2.ellipse(acc, (int(x), int(y)), axes, float(rng.uniform(0, 180)), 0, 360, gray, -1, cv2.LINE_AA)
            elif kind == 2:  # paths, kerbs, cables
                d = rng.standard_normal(2) * scale_px * 3
                thickness = max(1, int(rng.uniform(0.03, 0.3) / res_m))
                cv2.line(acc, (int(x), int(y)), (int(x + d[0]), int(y + d[1])), gray, thickness, cv2.LINE_AA)
            else:  # fine speckle: gravel, leaves
                k = max(2, int(scale_px / 4))
                patch = rng.uniform(-contrast, contrast, (k, k)).astype(np.float32)
                y0, x0 = int(y) % (size - k), int(x) % (size - k)
                acc[y0 : y0 + k, x0 : x0 + k] += patch
    base = np.clip(acc, 0, 255).astype(np.uint8)
    levels = [base]
    while min(levels[-1].shape) > 256:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


@functools.lru_cache(maxsize=64)
def _landmark_texture(lm: Landmark, px_per_unit: int, black: int, white: int) -> tuple[NDArray[np.uint8], float]:
    """The landmark with its margin, and its texture px per metre; ``px_per_unit`` is per module/square."""
    if isinstance(lm, ArucoLandmark):
        dictionary = aruco_dictionary(lm.dictionary)
        bits = dictionary.markerSize
        if not 0 <= lm.marker_id < dictionary.bytesList.shape[0]:
            raise InputError(f"marker id {lm.marker_id} is not in dictionary {lm.dictionary}")
        modules = bits + 2
        marker = cv2.aruco.generateImageMarker(dictionary, lm.marker_id, modules * px_per_unit, borderBits=1)
        margin = round(lm.margin_modules * px_per_unit)
        tex = cv2.copyMakeBorder(marker, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
        ppm = modules * px_per_unit / lm.side_m
    else:
        cols, rows = lm.cols, lm.rows
        yy, xx = np.mgrid[0:rows, 0:cols]
        board = np.where((xx + yy) % 2 == 0, 0, 255).astype(np.uint8)
        board = cv2.resize(board, (cols * px_per_unit, rows * px_per_unit), interpolation=cv2.INTER_NEAREST)
        margin = round(lm.margin_squares * px_per_unit)
        tex = cv2.copyMakeBorder(board, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
        ppm = px_per_unit / lm.square_m
    tex = (tex.astype(np.float32) * ((white - black) / 255.0) + black).astype(np.uint8)
    return tex, ppm


def _units_per_m(lm: Landmark) -> float:
    if isinstance(lm, ArucoLandmark):
        return (aruco_dictionary(lm.dictionary).markerSize + 2) / lm.side_m
    return 1.0 / lm.square_m


# ---------------------------------------------------------------- camera effects (cached maps)


@functools.lru_cache(maxsize=4)
def _distortion_maps(camera: PinholeCamera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """For every raw pixel, the ideal pixel it sees (cv2.undistortPoints with P=K)."""
    v, u = np.mgrid[0 : camera.height_px, 0 : camera.width_px].astype(np.float64)
    ideal = camera.undistort_points(np.stack([u.ravel(), v.ravel()], 1))
    map_x = ideal[:, 0].reshape(u.shape).astype(np.float32)
    map_y = ideal[:, 1].reshape(u.shape).astype(np.float32)
    return cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)


@functools.lru_cache(maxsize=4)
def _unit_noise(height_px: int, width_px: int) -> NDArray[np.float32]:
    # A fixed field, sampled at a random offset each frame: drawing 2 M fresh normals costs ~25 ms.
    rng = np.random.default_rng(0x5EED)
    return rng.standard_normal((height_px + _NOISE_PAD_PX, width_px + _NOISE_PAD_PX), dtype=np.float32)


@functools.lru_cache(maxsize=8)
def _scaled_noise(height_px: int, width_px: int, sigma_milli: int) -> NDArray[np.int16]:
    return np.round(_unit_noise(height_px, width_px) * (sigma_milli / 1000.0)).astype(np.int16)


# Around each landmark the smear is the exact line kernel; this far beyond its outline (and at
# least _EXACT_MARGIN_PX) the ground gets a 1-D box of the same extent along the dominant axis.
_EXACT_MARGIN_FRAC = 0.75
_EXACT_MARGIN_PX = 160


def _smear(
    gray: NDArray[np.uint8],
    kernel: NDArray[np.float32],
    motion_px: tuple[float, float],
    landmarks_px: list[tuple[Array, Array]],
) -> NDArray[np.uint8]:
    """Motion blur: exact near the landmarks, a cheap box far from them.

    The exact kernel over a whole 1920x1080 frame costs ~50 ms (filter2D goes through a DFT for a
    large kernel), which made rendering the simulator's bottleneck. What the detectors and the
    template matcher look at is the landmark and its surroundings; the far ground only has to be
    smeared by about the right amount.
    """
    h, w = gray.shape
    du, dv = abs(float(motion_px[0])), abs(float(motion_px[1]))
    box = (max(1, round(du) + 1), 1) if du >= dv else (1, max(1, round(dv) + 1))
    out = cv2.blur(gray, box, borderType=cv2.BORDER_REPLICATE)
    half = kernel.shape[0] // 2 + 1
    for px, front in landmarks_px:
        if not np.all(front):
            continue
        pts = px[1:]
        lo, hi = pts.min(0), pts.max(0)
        margin = max(_EXACT_MARGIN_PX, _EXACT_MARGIN_FRAC * float(np.max(hi - lo)))
        x0, y0 = int(max(0, lo[0] - margin)), int(max(0, lo[1] - margin))
        x1, y1 = int(min(w, hi[0] + margin)), int(min(h, hi[1] + margin))
        if x1 <= x0 or y1 <= y0:
            continue
        # Filter a region padded by the kernel, so the pasted part saw real neighbours.
        X0, Y0, X1, Y1 = max(0, x0 - half), max(0, y0 - half), min(w, x1 + half), min(h, y1 + half)
        exact = cv2.filter2D(gray[Y0:Y1, X0:X1], -1, kernel, borderType=cv2.BORDER_REPLICATE)
        out[y0:y1, x0:x1] = exact[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0]
    return out


# ---------------------------------------------------------------- the renderer


def _warp_landmark(
    out: NDArray[np.uint8], lm: Landmark, scene: Scene, H_pi: Array, *, width_px: int, height_px: int
) -> None:
    """Composite one landmark (with its margin) into ``out`` over its bounding box only."""
    hx, hy = _landmark_outline_m(lm)
    margin_m = (
        (lm.margin_modules / _units_per_m(lm)) if isinstance(lm, ArucoLandmark) else lm.margin_squares * lm.square_m
    )
    # Outline incl. margin, projected, to pick the texture resolution and the bounding box.
    s, c = math.sin(lm.yaw_rad), math.cos(lm.yaw_rad)
    right, up = np.array([-s, c]), np.array([c, s])
    ex, ey = hx + margin_m, hy + margin_m
    pts = [
        np.array([lm.north_m, lm.east_m]) + x * right + y * up for x, y in ((-ex, ey), (ex, ey), (ex, -ey), (-ex, -ey))
    ]
    ph = np.array([[p[0], p[1], 1.0] for p in pts]) @ H_pi.T
    if np.any(ph[:, 2] <= 1e-9):
        return  # part of the landmark is behind the camera: skip rather than fold it
    px = ph[:, :2] / ph[:, 2:3]
    x0, y0 = np.floor(px.min(0)).astype(int) - 2
    x1, y1 = np.ceil(px.max(0)).astype(int) + 2
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width_px), min(y1, height_px)
    if x1 <= x0 or y1 <= y0:
        return
    edge_px = max(np.linalg.norm(px[(k + 1) % 4] - px[k]) for k in range(4))
    needed_ppm = edge_px / (2 * max(ex, ey))  # image px per metre at the landmark's largest scale
    units_per_m = _units_per_m(lm)
    px_per_unit = 4
    while px_per_unit * units_per_m < needed_ppm and px_per_unit < 512:
        px_per_unit *= 2
    tex, ppm = _landmark_texture(lm, px_per_unit, scene.black_level, scene.white_level)
    while max(tex.shape) > _MAX_LANDMARK_TEXTURE_PX and px_per_unit > 4:
        px_per_unit //= 2
        tex, ppm = _landmark_texture(lm, px_per_unit, scene.black_level, scene.white_level)
    T = _texture_to_plane(tex.shape[1], tex.shape[0], ppm, north_m=lm.north_m, east_m=lm.east_m, yaw_rad=lm.yaw_rad)
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    H = shift @ H_pi @ T
    rgba = np.dstack([tex, np.full_like(tex, 255)])
    warped = cv2.warpPerspective(rgba, H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    alpha = warped[:, :, 1].astype(np.uint16)
    region = out[y0:y1, x0:x1]
    blended = (region.astype(np.uint16) * (255 - alpha) + warped[:, :, 0].astype(np.uint16) * alpha + 127) // 255
    region[...] = blended.astype(np.uint8)


def _ground_and_sky(
    scene: Scene, camera: PinholeCamera, R_nc: Array, C: Array, H_pi: Array, rows: tuple[int, int] | None = None
) -> NDArray[np.uint8]:
    """The ground seen through ``H_pi`` (plane to image), and the sky where rays do not go down.

    ``rows``: only image rows ``[first, end)``, ``H_pi`` already shifted up by ``first`` (a band).
    """
    first, end = rows if rows is not None else (0, camera.height_px)
    w, h = camera.width_px, end - first
    # One warp of the cached texture, at the pyramid level matching the centre footprint.
    levels = _ground_pyramid(
        scene.ground_seed,
        scene.ground_extent_m,
        scene.ground_res_m,
        scene.ground_mean,
        scene.ground_contrast,
        scene.clutter,
    )
    Kinv = np.linalg.inv(camera.K)
    ray_c = Kinv @ np.array([camera.cx_px, camera.cy_px, 1.0])
    ray_n = R_nc @ ray_c
    footprint_m = scene.ground_res_m
    if ray_n[2] > 1e-3:
        dist_m = -C[2] / ray_n[2] * np.linalg.norm(ray_n)
        footprint_m = dist_m / camera.fx_px
    level = 0
    while level + 1 < len(levels) and scene.ground_res_m * 2 ** (level + 1) <= footprint_m * 1.5:
        level += 1
    tex = levels[level]
    T = _texture_to_plane(
        tex.shape[1], tex.shape[0], 1.0 / (scene.ground_res_m * 2**level), north_m=0.0, east_m=0.0, yaw_rad=0.0
    )
    gray = cv2.warpPerspective(tex, H_pi @ T, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)

    # Sky: pixels whose ray does not go down (the homography folds them onto the ground).
    a, b, c0 = R_nc[2, :] @ Kinv
    corners_down = [a * u + b * v + c0 for u, v in ((0, first), (w - 1, first), (0, end - 1), (w - 1, end - 1))]
    if min(corners_down) <= 1e-3:
        vv, uu = np.ogrid[first:end, 0:w]
        gray[(a * uu + b * vv + c0) <= 1e-3] = SKY_GRAY

    return gray


RowBands = tuple[tuple[int, Array, Array], ...]
"""A rolling shutter's exposure: ``(first_row, R_nc, camera_pos_ned_m)`` per band of rows, in row
order from 0; each band runs to the next one's first row."""


def _band_rows(bands: RowBands, height_px: int) -> list[tuple[int, int]]:
    firsts = [b[0] for b in bands]
    return list(zip(firsts, [*firsts[1:], height_px], strict=True))


def _draw_bands(scene: Scene, camera: PinholeCamera, bands: RowBands) -> NDArray[np.uint8]:
    """The ground, sky and landmarks, each band of rows seen from its own pose."""
    w, h = camera.width_px, camera.height_px
    gray = np.empty((h, w), dtype=np.uint8)
    for (first, end), (_, R_nc, C) in zip(_band_rows(bands, h), bands, strict=True):
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -first], [0.0, 0.0, 1.0]])
        H_pi = shift @ plane_to_image_homography(camera, R_nc, C)
        view = gray[first:end]
        view[...] = _ground_and_sky(scene, camera, R_nc, C, H_pi, rows=(first, end))
        for lm in scene.landmarks:
            H_lm = shift @ landmark_to_image_homography(camera, R_nc, C, lm)
            _warp_landmark(view, lm, scene, H_lm, width_px=w, height_px=end - first)
    return gray


def _project_rolling(camera: PinholeCamera, bands: RowBands, pts_ned: Array) -> tuple[Array, Array]:
    """:func:`project_ned` for a rolling shutter: each point by the pose of the band it lands in.

    Two passes from the middle band (the row a point lands in depends on that band's pose); the
    band is looked up by ideal row, as the bands are drawn (distortion bends rows a little).
    """
    middle = bands[len(bands) // 2]
    px, front = project_ned(camera, middle[1], middle[2], pts_ned)
    firsts = np.array([b[0] for b in bands])
    for _ in range(2):
        ideal_v = camera.undistort_points(px)[:, 1] if camera.has_distortion else px[:, 1]
        which = np.clip(np.searchsorted(firsts, ideal_v, side="right") - 1, 0, len(bands) - 1)
        for k in np.unique(which):
            sel = which == k
            px[sel], front[sel] = project_ned(camera, bands[k][1], bands[k][2], pts_ned[sel])
    return px, front


def render_frame(
    scene: Scene,
    camera: PinholeCamera,
    R_nc: Array,
    camera_pos_ned_m: Array,
    rng: np.random.Generator,
    *,
    blur_motion_px: tuple[float, float] = (0.0, 0.0),
    noise_sigma: float = 0.0,
    row_bands: RowBands | None = None,
) -> RenderedFrame:
    """Render what ``camera`` at ``camera_pos_ned_m`` with attitude ``R_nc`` sees of ``scene``.

    ``blur_motion_px`` is the image motion ``(du, dv)`` during the exposure (linear blur, centred on
    the mid-exposure pose); ``noise_sigma`` is the sensor noise in grey levels; ``rng`` draws the
    noise; ``row_bands``: a rolling shutter, each band of rows from its own pose (then ``R_nc`` and
    ``camera_pos_ned_m`` only place the blur). Returns the uint8 image, shape (height, width),
    and each landmark's truth (where it is in this image, bands and all).
    """
    R_nc = np.asarray(R_nc, dtype=np.float64)
    C = np.asarray(camera_pos_ned_m, dtype=np.float64).reshape(3)
    if C[2] >= 0.0 or (row_bands is not None and any(b[2][2] >= 0.0 for b in row_bands)):
        raise InputError(f"camera must be above the ground plane (down < 0), got down = {C[2]:.3f} m")
    w, h = camera.width_px, camera.height_px
    if row_bands:
        gray = _draw_bands(scene, camera, row_bands)
    else:
        H_pi = plane_to_image_homography(camera, R_nc, C)
        gray = _ground_and_sky(scene, camera, R_nc, C, H_pi)
        for lm in scene.landmarks:
            _warp_landmark(gray, lm, scene, landmark_to_image_homography(camera, R_nc, C, lm), width_px=w, height_px=h)

    if camera.has_distortion:
        m1, m2 = _distortion_maps(camera)
        gray = cv2.remap(gray, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    if row_bands:
        projected = [_project_rolling(camera, row_bands, landmark_points_ned(lm)) for lm in scene.landmarks]
    else:
        projected = [project_ned(camera, R_nc, C, landmark_points_ned(lm)) for lm in scene.landmarks]
    kernel = motion_blur_kernel(blur_motion_px)
    if kernel is not None:
        gray = _smear(gray, kernel, blur_motion_px, projected)

    if noise_sigma > 0.0:
        field = _scaled_noise(h, w, round(noise_sigma * 1000))
        dy, dx = rng.integers(0, _NOISE_PAD_PX, 2)
        # One saturating add into uint8 (= clip(gray + noise, 0, 255)): no frame-sized int16
        # temporaries, each of which costs page faults when large blocks are mmapped.
        gray = cv2.add(gray, field[dy : dy + h, dx : dx + w], dtype=cv2.CV_8U)

    truths = []
    for k, (lm, (px, front)) in enumerate(zip(scene.landmarks, projected, strict=True)):
        inside = bool(np.all((px[1:, 0] >= 0) & (px[1:, 0] <= w - 1) & (px[1:, 1] >= 0) & (px[1:, 1] <= h - 1)))
        all_front = bool(np.all(front))
        truths.append(
            LandmarkTruth(
                index=k,
                marker_id=lm.marker_id if isinstance(lm, ArucoLandmark) else None,
                center_px=(float(px[0, 0]), float(px[0, 1])),
                corners_px=tuple((float(p[0]), float(p[1])) for p in px[1:]),
                in_front=all_front,
                visible=all_front and inside,
            )
        )
    return RenderedFrame(gray=gray, truths=tuple(truths))


def look_at(
    scene: Scene,
    *,
    tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    roll_deg: float = 0.0,
    distance_m: float = 10.0,
    target_ne: tuple[float, float] = (0.0, 0.0),
    offset_px: tuple[float, float] = (0.0, 0.0),
    camera: PinholeCamera = PAPER_CAMERA,
    blur_motion_px: tuple[float, float] = (0.0, 0.0),
    noise_sigma: float = 0.0,
    seed: int = 0,
) -> RenderedFrame:
    """Render with the optical axis on ``target_ne`` from ``distance_m``, then turned so the target
    lands ``offset_px`` from the principal point."""
    R = camera_to_ned(math.radians(roll_deg), math.radians(tilt_deg), math.radians(azimuth_deg))
    target = np.array([target_ne[0], target_ne[1], 0.0])
    pos = target - distance_m * R[:, 2]
    # Turn the camera about its own axes so that the target moves by offset_px in the image.
    ax = math.atan2(offset_px[0], camera.fx_px)
    ay = math.atan2(offset_px[1], camera.fy_px)
    c, s = math.cos(-ax), math.sin(-ax)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c, s = math.cos(ay), math.sin(ay)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    R = R @ Ry @ Rx
    return render_frame(
        scene, camera, R, pos, np.random.default_rng(seed), blur_motion_px=blur_motion_px, noise_sigma=noise_sigma
    )
