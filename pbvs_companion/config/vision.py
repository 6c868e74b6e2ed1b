"""Landmark detection and tracking (owned by the Vision issue)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pbvs_companion.config._base import Section


class VisionConfig(Section):
    detector: Literal["aruco", "chessboard", "contour"] = "aruco"
    aruco_dictionary: str = Field(default="4X4_50", min_length=1)
    chessboard_pattern: tuple[int, int] = (8, 6)
    frame_budget_ms: float = Field(default=20.0, gt=0.0, le=1000.0)
