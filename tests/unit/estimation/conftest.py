"""Fixtures the estimation tests share."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from pbvs_companion.config.estimation import LandmarkAttitudeConfig
from pbvs_companion.estimation.landmark_azimuth import LandmarkAttitudeFilter


@pytest.fixture(scope="session")
def make_landmark_filter() -> Callable[..., LandmarkAttitudeFilter]:
    """Builds the landmark attitude filter these tests fly (a factory: each call a fresh filter).

    Session-scoped because it holds no state, so hypothesis tests may use it too.
    """

    def make(*, fuse_tilt: bool = True) -> LandmarkAttitudeFilter:
        # The shipped defaults: tau 3 s / 60 s, azimuth prior 10 deg, alignment 1 deg, 20 ms, 0.999, 15.
        return LandmarkAttitudeFilter(LandmarkAttitudeConfig(fuse_tilt=fuse_tilt))

    return make
