"""Noise processes: RMS and band as asked (FFT), exact derivatives, determinism, random-walk growth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.sim.noise import (
    band_noise,
    evaluate_together,
    random_walk,
    stream,
    uniform_symmetric,
    white_noise,
)


def _band_power_fraction(x: np.ndarray, rate_hz: float, band: tuple[float, float]) -> float:
    spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    freqs = np.fft.rfftfreq(x.size, 1.0 / rate_hz)
    # One bin of slack either side for the window's leakage.
    df = freqs[1]
    inside = (freqs >= band[0] - 2 * df) & (freqs <= band[1] + 2 * df)
    return float(spectrum[inside].sum() / spectrum.sum())


@pytest.mark.parametrize(
    ("rms", "band"), [((2.1, 3.3), (3.0, 10.0)), ((1.0, 0.5), (0.5, 2.0)), ((1.5, 1.5), (40.0, 120.0))]
)
def test_band_noise_has_the_rms_and_band_asked(rms, band):
    rate_hz = 4.0 * band[1] + 10.0
    t = np.arange(0.0, 200.0, 1.0 / rate_hz)
    noise = band_noise(stream(3, "test"), rms, band)
    x = noise(t)
    assert x.shape == (t.size, 2)
    np.testing.assert_allclose(np.sqrt(np.mean(x**2, axis=0)), rms, rtol=0.05)
    np.testing.assert_allclose(noise.rms, rms)
    for c in range(2):
        assert _band_power_fraction(x[:, c], rate_hz, band) > 0.99
        # Not a single tone: the power is spread over the band (no bin over 15 % of it).
        spectrum = np.abs(np.fft.rfft(x[:, c])) ** 2
        assert spectrum.max() / spectrum.sum() < 0.15


def test_derivatives_are_exact():
    noise = band_noise(stream(1, "d"), [1.0, 2.0, 0.5], (0.5, 2.0))
    t = np.linspace(0.0, 20.0, 4001)
    h = 1e-5
    numeric = (noise(t + h) - noise(t - h)) / (2.0 * h)
    np.testing.assert_allclose(noise.derivative(t, 1), numeric, atol=1e-5)
    numeric2 = (noise.derivative(t + h, 1) - noise.derivative(t - h, 1)) / (2.0 * h)
    np.testing.assert_allclose(noise.derivative(t, 2), numeric2, atol=1e-4)


def test_filtered_applies_the_transfer_function():
    noise = band_noise(stream(1, "f"), 1.0, (1.0, 3.0), 1)
    t = np.linspace(0.0, 30.0, 3001)
    # A pure integrator 1/s maps the derivative back onto the process.
    integrated = noise.filtered(lambda s: 1.0 / s)
    np.testing.assert_allclose(integrated.derivative(t, 1), noise(t), atol=1e-9)
    np.testing.assert_allclose(noise.filtered(np.ones_like)(t), noise(t), atol=1e-12)
    np.testing.assert_allclose(noise.scaled(3.0)(t), 3.0 * noise(t), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(min_value=-100.0, max_value=1000.0), min_size=1, max_size=40))
def test_values_do_not_depend_on_the_query(times):
    noise = band_noise(stream(7, "q"), [1.0, 0.2], (0.1, 5.0))
    together = noise(np.asarray(times))
    one_by_one = np.array([noise(t) for t in times])
    np.testing.assert_allclose(together, one_by_one, atol=1e-12)
    pos, vel = evaluate_together(np.asarray(times), [(noise, 0), (noise, 1)])
    np.testing.assert_allclose(pos, together, atol=1e-12)
    np.testing.assert_allclose(vel, noise.derivative(np.asarray(times)), atol=1e-9)


def test_streams_are_deterministic_and_independent():
    a1 = band_noise(stream(5, "a"), 1.0, (1.0, 2.0), 1)
    a2 = band_noise(stream(5, "a"), 1.0, (1.0, 2.0), 1)
    b = band_noise(stream(5, "b"), 1.0, (1.0, 2.0), 1)
    other_seed = band_noise(stream(6, "a"), 1.0, (1.0, 2.0), 1)
    t = np.linspace(0.0, 10.0, 100)
    np.testing.assert_array_equal(a1(t), a2(t))
    assert not np.allclose(a1(t), b(t))
    assert not np.allclose(a1(t), other_seed(t))


def test_zero_rms_is_silent_and_bad_bands_are_refused():
    assert np.all(band_noise(stream(1, "z"), 0.0, (1.0, 2.0), 3)(np.linspace(0, 5, 50)) == 0.0)
    with pytest.raises(ValueError, match="band"):
        band_noise(stream(1, "z"), 1.0, (3.0, 2.0))


def test_random_walk_grows_as_asked():
    walk = random_walk(stream(2, "walk"), sigma=0.5, per_s=600.0, duration_s=600.0, n_channels=400, step_s=1.0)
    assert walk(0.0) == pytest.approx(np.zeros(400))
    at_end = walk(600.0)
    assert np.std(at_end) == pytest.approx(0.5, rel=0.12)
    assert np.std(walk(150.0)) == pytest.approx(0.25, rel=0.15)  # sqrt(t) growth
    # Interpolation between grid points is linear.
    np.testing.assert_allclose(walk(10.5), 0.5 * (walk(10.0) + walk(11.0)))


def test_white_noise_is_held_per_sample():
    white = white_noise(stream(2, "white"), [0.15, 1.0], rate_hz=200.0, duration_s=100.0, n_channels=2)
    t = np.arange(0.0, 100.0, 1.0 / 200.0)
    x = white.held(t)
    np.testing.assert_allclose(np.std(x, axis=0), [0.15, 1.0], rtol=0.05)
    np.testing.assert_array_equal(white.held(1.0), white.held(1.0 + 0.4 / 200.0))
    assert abs(np.corrcoef(x[:-1, 1], x[1:, 1])[0, 1]) < 0.05


def test_uniform_symmetric_is_bounded():
    x = uniform_symmetric(stream(1, "u"), math.radians(0.5), 10000)
    assert np.max(np.abs(x)) <= math.radians(0.5)
    assert np.max(np.abs(x)) > 0.95 * math.radians(0.5)
