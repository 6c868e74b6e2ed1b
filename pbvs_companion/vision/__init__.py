"""Landmark vision: camera model, detectors (ArUco, chessboard, contour) and the ROI tracker (docs/vision.md).

This package may import cv2; the pure model (pbvs_companion.model) must not.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from pbvs_companion.errors import InputError

if TYPE_CHECKING:
    from pbvs_companion.config.vision import VisionConfig
    from pbvs_companion.vision.detector import Detector
    from pbvs_companion.vision.template import TemplateMatcher
    from pbvs_companion.vision.tracker import Tracker

DETECTOR_NAMES = ("aruco", "chessboard", "contour")


def make_detector(
    kind: str,
    *,
    dictionary: str = "4X4_50",
    pattern: tuple[int, int] = (8, 6),
    ids: Iterable[int] | None = None,
    chessboard_refine: str = "subpix",
    cpu_factor: float = 1.0,
    max_work_px: int | None = None,
    min_marker_frac: float | None = None,
) -> Detector:
    """A detector by name; ``pattern`` is inner corners (cols, rows); ``ids`` filters ArUco ids."""
    extra: dict[str, float] = {} if max_work_px is None else {"max_work_px": max_work_px}
    if kind == "aruco":
        from pbvs_companion.vision.aruco import ArucoDetector

        if min_marker_frac is not None:
            extra["min_marker_frac"] = min_marker_frac  # type: ignore[assignment]
        return ArucoDetector(dictionary, ids, cpu_factor=cpu_factor, **extra)
    if pattern[0] < 2 or pattern[1] < 2:
        raise InputError(f"chessboard pattern needs at least 2x2 inner corners, got {pattern[0]}x{pattern[1]}")
    if kind == "chessboard":
        from pbvs_companion.vision.chessboard import ChessboardDetector

        if chessboard_refine not in ("subpix", "sb"):
            raise InputError(f"unknown chessboard refinement {chessboard_refine!r}")
        return ChessboardDetector(pattern, refine=chessboard_refine, cpu_factor=cpu_factor, **extra)  # type: ignore[arg-type]
    if kind == "contour":
        from pbvs_companion.vision.contour import ContourDetector

        return ContourDetector(pattern, cpu_factor=cpu_factor, **extra)
    raise InputError(f"unknown detector {kind!r} (choose from {', '.join(DETECTOR_NAMES)})")


def detector_from_config(cfg: VisionConfig, ids: Iterable[int] | None = None) -> Detector:
    """The configured detector; ``ids`` are the surveyed ArUco ids (site.landmarks[*].marker_id)."""
    return make_detector(
        cfg.detector,
        dictionary=cfg.aruco_dictionary,
        pattern=cfg.chessboard_pattern,
        ids=ids,
        chessboard_refine=cfg.chessboard_refine,
        cpu_factor=cfg.cpu_factor,
        min_marker_frac=cfg.aruco_min_marker_frac if cfg.detector == "aruco" else None,
    )


def tracker_from_config(cfg: VisionConfig, width_px: int, height_px: int, ids: Iterable[int] | None = None) -> Tracker:
    """The configured detector wrapped in a tracker for frames of the given size."""
    from pbvs_companion.vision.tracker import Tracker

    return Tracker(
        detector_from_config(cfg, ids),
        width_px,
        height_px,
        budget_ms=cfg.frame_budget_ms,
        max_misses=cfg.max_misses,
        roi_margin=cfg.roi_margin,
        roi_growth=cfg.roi_growth,
        matcher=_matcher_from_config(cfg),
        detect_max_blur_px=cfg.detect_max_blur_px,
        template_max_blur_px=cfg.template_max_blur_px,
        refine_max_blur_px=cfg.refine_max_blur_px,
        refined_size_sigma_rel=cfg.refined_size_sigma_rel,
    )


def _matcher_from_config(cfg: VisionConfig) -> TemplateMatcher | None:
    if not cfg.template_enabled:
        return None
    from pbvs_companion.vision.template import TemplateMatcher

    return TemplateMatcher(
        search_px=cfg.template_search_px,
        min_score=cfg.template_min_score,
        max_age_ns=round(cfg.template_max_age_s * 1e9),
    )


def parse_pattern(text: str) -> tuple[int, int]:
    """``"8x6"`` -> (8, 6); raise InputError otherwise."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise InputError(f"pattern must be COLSxROWS (inner corners), e.g. 8x6, got {text!r}") from None
    if cols < 2 or rows < 2 or cols > 64 or rows > 64:
        raise InputError(f"pattern must be between 2x2 and 64x64 inner corners, got {text!r}")
    return cols, rows
