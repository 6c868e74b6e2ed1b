"""The live detector's corner error against the renderer's truth, by marker size, view angle, smear
and rolling shutter (docs/estimation.md, "Landmark attitude: the corner noise").

Renders a scenario's first landmark with the scenario's camera and sensor noise (the simulator's
renderer, whose ``LandmarkTruth.corners_px`` are the true outer corners, rolling shutter included)
from a grid of ranges, tilts, smear lengths and rolling-shutter turn rates, each cell a few random
views (azimuth, roll, where in the image), and runs the daemon's detector on each frame the two
ways the tracker does: ``detect`` in a region around the board, and ``refine_from`` a prediction
1 px off (a template match's corners, refined). Per cell it prints the corners' error (RMS per axis,
px), the share of it common to all four (a shift of the whole board, which turns the pose about
the optical axis' perpendiculars but not about the normal), and the normalized error of the pose's
rotation (``e^T P^-1 e`` over 3, where 1 is honest) under the daemon's corner-noise model
(:func:`pbvs_companion.estimation.landmark_azimuth.corner_sigma_px`) against the pose from the
true corners.

    python tools/corner_error.py --scenario field-realistic [--views 6] [--json FILE]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from pbvs_companion.config.estimation import LandmarkAttitudeConfig
from pbvs_companion.estimation.landmark_azimuth import (
    _ippe_candidates,
    board_corners,
    corner_sigma_px,
    pose_rotation_covariance,
    rotation_vector,
)
from pbvs_companion.model.rotation import camera_to_ned, rot_x, rot_y
from pbvs_companion.sim.render import ChessboardLandmark, Scene, render_frame
from pbvs_companion.sim.runner import _scene
from pbvs_companion.sim.scenario import load_scenario
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.chessboard import ChessboardDetector
from pbvs_companion.vision.detector import Roi

RANGES_M = (5.0, 9.0, 14.0, 20.0)
TILTS_DEG = (0.0, 30.0, 50.0)
SMEARS_PX = (0.0, 4.0, 9.0)
RS_RATES_RAD_S = (0.0, 1.0, 2.5)  # the camera's turn during the readout (paper-field's jitter: ~2.2 rms)
_BAND_ROWS = 30


def _pose(rng: np.random.Generator, range_m: float, tilt_deg: float, camera: PinholeCamera) -> tuple[Any, Any]:
    az = rng.uniform(0.0, 2.0 * math.pi)
    roll = rng.uniform(-0.2, 0.2)
    R = camera_to_ned(roll, math.radians(tilt_deg), az)
    R = R @ rot_x(rng.uniform(-0.12, 0.12)) @ rot_y(rng.uniform(-0.2, 0.2))  # board off the centre
    target = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.0])
    return R, target - range_m * R[:, 2]


def _bands(R: Any, C: Any, rate_rad_s: float, readout_s: float, height_px: int, rng: np.random.Generator) -> Any:
    if rate_rad_s <= 0.0:
        return None
    axis = rng.normal(size=3)
    axis[2] = 0.0  # pitch and yaw of the camera, as the gimbal's jitter turns it
    axis *= rate_rad_s / np.linalg.norm(axis)
    out = []
    for first in range(0, height_px, _BAND_ROWS):
        row = 0.5 * (first + min(first + _BAND_ROWS, height_px) - 1)
        dt = readout_s * (row / (height_px - 1) - 0.5)
        out.append((first, R @ cv2.Rodrigues(axis * dt)[0], C))
    return tuple(out)


def _matched(detected: Any, truth: Any) -> Any | None:
    """Detected corners put in the truth's order (nearest), or None if they are not the board."""
    d = np.asarray(detected, dtype=float).reshape(4, 2)
    out = np.empty_like(truth)
    for k in range(4):
        j = int(np.argmin(np.linalg.norm(d - truth[k], axis=1)))
        out[k] = d[j]
    return out if np.max(np.linalg.norm(out - truth, axis=1)) < 8.0 else None


def _rotation(obj: Any, px: Any, K: Any, near: Any | None = None) -> tuple[Any, Any] | None:
    """The planar PnP's pose; of its two twins the one nearest ``near`` (as the daemon's prior picks)."""
    norm = cv2.undistortPoints(px.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    candidates = _ippe_candidates(obj, norm)
    if not candidates:
        return None
    if near is None:
        R, t, _ = min(candidates, key=lambda c: c[2])
    else:
        R, t, _ = min(candidates, key=lambda c: float(np.linalg.norm(rotation_vector(c[0] @ near.T))))
    return R, t


def run_cell(
    scenario: Any,
    range_m: float,
    tilt_deg: float,
    smear_px: float,
    rs_rate: float,
    views: int,
    seed: int,
    config: LandmarkAttitudeConfig,
) -> dict[str, Any]:
    cam = scenario.camera
    camera = PinholeCamera(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px)
    scene: Scene = _scene(scenario)
    lm = scene.landmarks[0]
    assert isinstance(lm, ChessboardLandmark), "the corner study is of a chessboard"
    detector = ChessboardDetector((lm.cols - 1, lm.rows - 1))
    width_m, height_m = lm.cols * lm.square_m, lm.rows * lm.square_m
    obj = board_corners(width_m, height_m)
    K = camera.K
    cfg = config
    rng = np.random.default_rng(seed)
    readout_s = cam.rolling_shutter_ms * 1e-3 or 0.02  # the scenario's readout (20 ms where it has none)
    errs: dict[str, list[Any]] = {"detect": [], "refine": []}
    nees: dict[str, list[float]] = {"detect": [], "refine": []}
    side: list[float] = []
    for _ in range(views):
        R, C = _pose(rng, range_m, tilt_deg, camera)
        ang = rng.uniform(0.0, 2.0 * math.pi)
        smear = (smear_px * math.cos(ang), smear_px * math.sin(ang))
        bands = _bands(R, C, rs_rate, readout_s, cam.height_px, rng)
        frame = render_frame(
            scene, camera, R, C, rng, blur_motion_px=smear, noise_sigma=cam.noise_sigma_grey, row_bands=bands
        )
        truth_lm = frame.truths[0]
        if not truth_lm.visible:
            continue
        truth = np.asarray(truth_lm.corners_px, dtype=float)
        side_px = float(np.mean(np.linalg.norm(truth - np.roll(truth, 1, axis=0), axis=1)))
        side.append(side_px)
        ref = _rotation(obj, truth, K)
        roi = Roi.bounding(truth).clip(cam.width_px, cam.height_px)
        found = {
            "detect": detector.detect(frame.gray, Roi.around(roi.center_px, roi.w * 1.9, roi.h * 1.9), 0),
            "refine": [detector.refine_from(frame.gray, truth + rng.normal(0.0, 1.0, truth.shape), 0)],
        }
        for how, dets in found.items():
            det = next((d for d in dets if d is not None), None)
            px = None if det is None else _matched(det.corners_px, truth)
            if px is None or ref is None:
                continue
            errs[how].append(px - truth)
            est = _rotation(obj, px, K, near=ref[0])
            if est is None:
                continue
            e = rotation_vector(est[0] @ ref[0].T)
            readout_px = cam.fx_px * rs_rate * readout_s
            sigma = corner_sigma_px(
                cfg.corner_sigma_px, smear_px, cfg.corner_sigma_smear_frac, readout_px, cfg.corner_sigma_readout_frac
            )
            P = pose_rotation_covariance(ref[0], ref[1], obj, sigma / cam.fx_px)
            nees[how].append(float(e @ np.linalg.solve(P, e)) / 3.0)
    out: dict[str, Any] = {
        "range_m": range_m,
        "tilt_deg": tilt_deg,
        "smear_px": smear_px,
        "rs_rate_rad_s": rs_rate,
        "side_px": round(float(np.mean(side)), 1) if side else None,
    }
    for how in ("detect", "refine"):
        e = np.asarray(errs[how]).reshape(-1, 4, 2)
        if len(e) == 0:
            out[how] = {"n": 0}
            continue
        common = e.mean(axis=1)  # the whole board's shift, per view
        out[how] = {
            "n": len(e),
            "rms_px": round(float(np.sqrt(np.mean(e**2))), 3),
            "common_rms_px": round(float(np.sqrt(np.mean(common**2))), 3),
            "max_px": round(float(np.max(np.abs(e))), 3),
            "nees_mean": round(float(np.mean(nees[how])), 2) if nees[how] else None,
            "nees_p90": round(float(np.percentile(nees[how], 90)), 2) if nees[how] else None,
        }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="field-realistic")
    p.add_argument("--views", type=int, default=6, help="random views per cell")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", help="also write every cell as JSON")
    defaults = LandmarkAttitudeConfig()
    p.add_argument("--floor", type=float, default=defaults.corner_sigma_px, help="corner_sigma_px to judge")
    p.add_argument("--smear-frac", type=float, default=defaults.corner_sigma_smear_frac)
    p.add_argument("--readout-frac", type=float, default=defaults.corner_sigma_readout_frac)
    args = p.parse_args(argv)
    config = LandmarkAttitudeConfig(
        corner_sigma_px=args.floor, corner_sigma_smear_frac=args.smear_frac, corner_sigma_readout_frac=args.readout_frac
    )
    cv2.setNumThreads(1)
    scenario = load_scenario(args.scenario)
    cells = []
    grid = itertools.product(RANGES_M, TILTS_DEG, SMEARS_PX, RS_RATES_RAD_S)
    for k, (r, tilt, smear, rs) in enumerate(grid):
        cell = run_cell(scenario, r, tilt, smear, rs, args.views, args.seed * 1000 + k, config)
        cells.append(cell)
        row = f"{r:5.1f} m {tilt:4.0f} deg smear {smear:4.1f} px rs {rs:3.1f} rad/s side {cell['side_px']} px"
        for how in ("detect", "refine"):
            c = cell[how]
            if c["n"]:
                row += (
                    f" | {how} n={c['n']} rms {c['rms_px']:.2f} common {c['common_rms_px']:.2f}"
                    f" max {c['max_px']:.2f} nees {c['nees_mean']} p90 {c['nees_p90']}"
                )
            else:
                row += f" | {how} n=0"
        print(row, flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(cells, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
