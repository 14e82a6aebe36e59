"""The encoder against the statistics of an ideal quantizer and of Gaussian noise + quantization.

References: a uniform quantizer of step q has error uniform on [-q/2, q/2] (mean 0, std q/√12)
when the angle's position within a count is uniform; adding independent Gaussian noise of σ counts
before rounding gives error variance σ²q² + q²/12 (the rounding error of a value whose fractional
part is uniform is independent of the noise). scipy.stats gives the distribution tests.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ddrobot.errors import InputError
from ddrobot.sensors import Encoder

COUNTS = 4096
Q = 2 * np.pi / COUNTS
N = 200_000


@pytest.fixture(scope="module")
def angles() -> np.ndarray:
    return np.random.default_rng(12345).uniform(-20.0, 20.0, size=(N // 2, 2))


def test_resolution_is_one_count():
    assert Encoder(COUNTS).resolution == pytest.approx(2 * np.pi / 4096, rel=1e-15)
    assert Encoder(0).resolution == 0.0


def test_ideal_encoder_returns_the_angle_unchanged(angles):
    enc = Encoder(counts_per_rev=0, noise_counts=0.0)
    np.testing.assert_array_equal(enc.read(angles, enc.rng()), angles)


def test_noise_free_readings_are_whole_counts_within_half_a_count(angles):
    enc = Encoder(COUNTS, noise_counts=0.0)
    reading = enc.read(angles, enc.rng())
    counts = reading / Q
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    err = reading - angles
    assert np.max(np.abs(err)) <= Q / 2 * (1 + 1e-9)
    # a reading is the nearest count: no other whole count is closer
    assert np.all(np.abs(err) <= np.abs(reading + Q - angles) + 1e-15)
    assert np.all(np.abs(err) <= np.abs(reading - Q - angles) + 1e-15)


def test_noise_free_error_is_uniform_with_std_q_over_sqrt12(angles):
    enc = Encoder(COUNTS, noise_counts=0.0)
    err = (enc.read(angles, enc.rng()) - angles).ravel()
    sigma = Q / np.sqrt(12)
    assert abs(err.mean()) < 5 * sigma / np.sqrt(err.size)
    # std of a sample std of a uniform variable: σ·sqrt((κ-1)/4N) with kurtosis κ = 9/5
    assert err.std() == pytest.approx(sigma, abs=5 * sigma * np.sqrt(0.8 / 4 / err.size))
    assert stats.kstest(err, stats.uniform(loc=-Q / 2, scale=Q).cdf).pvalue > 1e-3


@pytest.mark.parametrize("sigma_counts", [0.3, 0.5, 2.0])
def test_noise_error_std_is_sqrt_sigma2_q2_plus_q2_over_12(angles, sigma_counts):
    enc = Encoder(COUNTS, noise_counts=sigma_counts, seed=7)
    reading = enc.read(angles, enc.rng())
    np.testing.assert_allclose(reading / Q, np.round(reading / Q), rtol=0, atol=1e-9)  # still counts
    err = (reading - angles).ravel()
    expected = Q * np.sqrt(sigma_counts**2 + 1 / 12)
    assert abs(err.mean()) < 5 * expected / np.sqrt(err.size)
    assert err.std() == pytest.approx(expected, rel=0.01)
    # and not the noise-free value: the noise is really there
    assert abs(err.std() - Q / np.sqrt(12)) > 0.05 * Q


def test_large_noise_error_is_gaussian():
    # σ = 3 counts ≫ 1: the error is nearly N(0, σ²q² + q²/12)
    angles = np.random.default_rng(3).uniform(-3, 3, size=(50_000, 2))
    enc = Encoder(COUNTS, noise_counts=3.0, seed=11)
    err = (enc.read(angles, enc.rng()) - angles).ravel()
    scale = Q * np.sqrt(9 + 1 / 12)
    assert stats.kstest(err, stats.norm(scale=scale).cdf).pvalue > 1e-3


def test_same_seed_same_readings_other_seed_other_readings(angles):
    a = Encoder(COUNTS, noise_counts=0.5, seed=42)
    b = Encoder(COUNTS, noise_counts=0.5, seed=42)
    c = Encoder(COUNTS, noise_counts=0.5, seed=43)
    first = a.read(angles, a.rng())
    np.testing.assert_array_equal(first, b.read(angles, b.rng()))
    np.testing.assert_array_equal(first, a.read(angles, a.rng()))  # rng() is a fresh generator
    other = c.read(angles, c.rng())
    assert np.mean(first != other) > 0.3  # σ = 0.5 counts moves a reading by a count often
    # one generator read twice draws new noise: successive ticks differ
    rng = a.rng()
    assert np.any(a.read(angles, rng) != a.read(angles, rng))


def test_noise_without_counts_and_bad_counts_are_rejected():
    with pytest.raises(InputError):
        Encoder(counts_per_rev=0, noise_counts=0.5)
    with pytest.raises(InputError):
        Encoder(counts_per_rev=-1)
    with pytest.raises(InputError):
        Encoder(counts_per_rev=1000.5)  # type: ignore[arg-type]
    with pytest.raises(InputError):
        Encoder(COUNTS, noise_counts=-0.1)
