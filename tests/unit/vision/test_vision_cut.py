"""detector.cut: the reduced work image maps back to the frame exactly, whatever the ratio."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.vision.detector import Roi, cut


def _blob(h: int, w: int, u: float, v: float, sigma_px: float) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return (20.0 + 200.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2.0 * sigma_px**2))).astype(np.uint8)


def _centroid(image: np.ndarray) -> tuple[float, float]:
    weight = image.astype(np.float64) - 20.0
    weight[weight < 0.0] = 0.0
    yy, xx = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return float((weight * xx).sum() / weight.sum()), float((weight * yy).sum() / weight.sum())


@settings(max_examples=60, deadline=None)
@given(
    w=st.integers(200, 1900),
    h=st.integers(200, 1000),
    fu=st.floats(0.2, 0.8),
    fv=st.floats(0.2, 0.8),
    work_fraction=st.floats(0.04, 0.95),
)
def test_a_feature_maps_back_to_its_frame_position(w, h, fu, fv, work_fraction):
    u, v = fu * w, fv * h
    # Wide enough to survive the reduction (a few work pixels), far enough from the edges.
    sigma_px = 6.0 / np.sqrt(work_fraction)
    gray = _blob(h, w, u, v, sigma_px)
    work = cut(gray, None, int(work_fraction * w * h))
    assert work is not None
    assert work.image.size <= work_fraction * w * h + 2 * (w + h)
    assert work.scale <= 1.0
    back = work.to_full(np.array([_centroid(work.image)]))[0]
    # The blob's own centroid in the frame; a work pixel's rounding and the < k edge pixels the box
    # average drops move the reduced one by a few hundredths of a work pixel.
    truth = _centroid(gray)
    assert np.hypot(back[0] - truth[0], back[1] - truth[1]) < 0.1 + 0.05 / work.scale


def test_an_roi_keeps_its_offset_through_the_reduction():
    gray = _blob(1080, 1920, 1300.3, 610.7, 25.0)
    work = cut(gray, Roi(1000, 400, 700, 500), 50_000)
    assert work is not None
    assert work.scale < 0.5  # the box-average-then-bilinear path
    back = work.to_full(np.array([_centroid(work.image)]))[0]
    truth = _centroid(gray)
    assert np.hypot(back[0] - truth[0], back[1] - truth[1]) < 0.1
