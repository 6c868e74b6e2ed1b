"""The ellipsoid fit recovers a known hard/soft iron, and refuses degenerate data."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.errors import InputError
from pbvs_companion.model.magcal import fit_ellipsoid, to_config_toml


def _random_directions(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_fit_recovers_hard_and_soft_iron(seed):
    rng = np.random.default_rng(seed)
    strength = 46.8
    true_field = _random_directions(rng, 600) * strength
    distortion = np.eye(3) + rng.uniform(-0.15, 0.15, (3, 3))
    offset = rng.uniform(-20.0, 20.0, 3)
    raw = true_field @ np.linalg.inv(distortion).T + offset + rng.normal(0.0, 0.1, (600, 3))
    cal = fit_ellipsoid(raw, field_strength_ut=strength)
    assert np.allclose(cal.hard_iron_ut, offset, atol=0.15)
    norms = np.linalg.norm(cal.apply(raw), axis=1)
    assert np.allclose(norms, strength, rtol=0.02)
    assert cal.residual_rms_percent < 1.0
    assert cal.coverage_fraction > 0.9


def test_a_flat_rotation_is_refused():
    rng = np.random.default_rng(1)
    angles = rng.uniform(0, 2 * np.pi, 200)
    flat = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(200)]) * 40.0
    with pytest.raises(InputError):
        fit_ellipsoid(flat)


def test_too_few_samples_are_refused():
    with pytest.raises(InputError, match="at least"):
        fit_ellipsoid(np.ones((10, 3)))


def test_config_snippet_loads_as_config(tmp_path):
    from pbvs_companion.config import parse_config

    rng = np.random.default_rng(3)
    raw = _random_directions(rng, 300) * 40.0 + np.array([5.0, -3.0, 2.0])
    snippet = to_config_toml(fit_ellipsoid(raw))
    import tomllib

    data = tomllib.loads(snippet)
    cfg = parse_config(
        {
            "version": 1,
            "site": {"landmarks": [{"marker_id": 0, "lat_deg": 0, "lon_deg": 0, "alt_m": 0}]},
            "estimation": data["estimation"],
        }
    )
    assert cfg.estimation.attitude.mag_hard_iron_ut == pytest.approx((5.0, -3.0, 2.0), abs=0.01)
