"""Landmark detection and tracking (docs/vision.md, "Config")."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from pbvs_companion.config._base import Section, non_negative, positive

# OpenCV finds boards of 2x2 to about 64x64 inner corners (pbvs_companion.vision.parse_pattern).
InnerCorners = Annotated[int, Field(ge=2, le=64)]


class VisionConfig(Section):
    """Detector choice and the tracker's time budget.

    ``chessboard_pattern`` counts *inner corners* per row and column (OpenCV's patternSize): a board
    of 9 x 7 squares is (8, 6). ``cpu_factor`` scales the detectors' cost estimates, which are
    measured on a 2-core x86 (one thread): set it to about 4 on a board four times slower.
    """

    detector: Literal["aruco", "chessboard", "contour"] = "aruco"
    aruco_dictionary: str = Field(
        default="4X4_50", min_length=1, max_length=32, description="checked against OpenCV's at start-up"
    )
    aruco_min_marker_frac: float = non_negative(
        0.01, le=0.5, description="smallest marker acquired over the whole frame, of its width"
    )
    chessboard_pattern: tuple[InnerCorners, InnerCorners] = (8, 6)
    chessboard_refine: Literal["subpix", "sb"] = "subpix"
    frame_budget_ms: float = positive(20.0, le=1000.0)
    max_misses: int = Field(default=5, ge=0, le=1000, description="misses before the tracker searches again")
    roi_margin: float = non_negative(0.45, le=10.0, description="ROI border, in landmark sizes per side")
    roi_growth: float = non_negative(0.6, le=10.0, description="ROI growth per missed frame")
    cpu_factor: float = positive(1.0, le=50.0)
    center_sigma_px: float = positive(0.3, le=50.0, description="1-sigma of a detected centre, per axis")
    # Motion-compensated template matching through blurred frames (vision/template.py).
    template_enabled: bool = True
    detect_max_blur_px: float = non_negative(
        10.0, le=1000.0, description="predicted smear above which the detector is not run"
    )
    template_max_blur_px: float = non_negative(
        5.0, le=1000.0, description="a detection this sharp (or sharper) becomes the template"
    )
    template_max_age_s: float = positive(
        4.0, le=60.0, description="the plane homography keeps a template good for seconds"
    )
    template_min_score: float = non_negative(0.5, le=1.0, description="normalised cross-correlation")
    template_search_px: float = Field(default=40.0, ge=4.0, le=500.0, description="search beyond the prediction")
    template_sigma_px: float = positive(1.0, le=50.0, description="1-sigma of a matched or refined centre, per axis")
    refine_max_blur_px: float = non_negative(
        10.0, le=1000.0, description="a match this sharp has its board corners refined (0 = never)"
    )
    refined_size_sigma_rel: float = positive(
        0.005, le=1.0, description="relative 1-sigma of a refined board's apparent size (its range)"
    )
