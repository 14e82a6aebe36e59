"""Corrector low-pass filter (eq. 11), notch filter and numerical derivative."""

import numpy as np
import pytest

from controllers import LowPassFilter, NotchFilter, NumericalDerivative

DT = 5e-4
WC = 2 * np.pi * 20


def response(block, omega):
    return block.discrete.frequency_response(omega)[:, 0, 0]


def test_lowpass_has_unity_dc_gain():
    lp = LowPassFilter([WC, 50.0], [0.7, 0.3], DT)
    np.testing.assert_allclose(response(lp, 0.0)[:, 0], 1.0, rtol=1e-13)
    y = lp.run(np.ones((6000, 2)), lp.reset(np.zeros(2)))
    np.testing.assert_allclose(y[-1], 1.0, rtol=1e-9)


@pytest.mark.parametrize("zeta", [0.4, 0.7, 1.2])
def test_lowpass_gain_and_phase_at_cutoff(zeta):
    # continuous design: |F(j wc)| = 1 / (2 zeta), phase -90 deg
    plain = response(LowPassFilter(WC, zeta, DT), WC)[0, 0]
    warped_wc = 2 / DT * np.tan(WC * DT / 2)  # where the plain bilinear filter really is
    design_at_warped = WC**2 / (WC**2 - warped_wc**2 + 2j * zeta * WC * warped_wc)
    assert plain == pytest.approx(design_at_warped, rel=1e-10)
    assert abs(plain) == pytest.approx(1 / (2 * zeta), rel=2e-3)
    assert np.degrees(np.angle(plain)) == pytest.approx(-90.0, abs=0.2)
    exact = response(LowPassFilter(WC, zeta, DT, prewarp=True), WC)[0, 0]
    assert abs(exact) == pytest.approx(1 / (2 * zeta), rel=1e-10)
    assert np.degrees(np.angle(exact)) == pytest.approx(-90.0, abs=1e-8)


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_lowpass_step_overshoot(zeta):
    lp = LowPassFilter(WC, zeta, DT)
    y = lp.run(np.ones((4000, 1)), lp.reset(0.0))
    overshoot = y.max() - 1.0
    assert overshoot == pytest.approx(np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=5e-3)


def test_lowpass_starts_from_rest_or_from_a_given_output():
    lp = LowPassFilter(WC, 0.7, DT)
    state = lp.reset(np.zeros(2))
    np.testing.assert_array_equal(lp.step(state, np.zeros(2)), 0.0)
    first = lp.step(lp.reset(np.zeros(2)), np.ones(2))
    assert np.all((first > 0) & (first < 0.01))  # a step from rest comes in slowly
    state = lp.reset([0.25, -3.0])
    for _ in range(10):
        np.testing.assert_allclose(lp.step(state, np.array([0.25, -3.0])), [0.25, -3.0])


def test_notch_rejects_its_centre_and_passes_the_rest():
    wn, width = 2 * np.pi * 330, 2 * np.pi * 80
    notch = NotchFilter(wn, width, DT)
    assert abs(response(notch, wn)[0, 0]) < 1e-9
    assert abs(response(notch, 0.0)[0, 0]) == pytest.approx(1.0, rel=1e-12)
    assert abs(response(notch, 2 * np.pi * 20)[0, 0]) == pytest.approx(1.0, abs=2e-3)
    # -3 dB edges of the continuous design, w+- = sqrt(wn^2 + width^2 / 4) +- width / 2, land
    # where the pre-warped bilinear map k tan(w dt / 2), k = wn / tan(wn dt / 2), sends them
    edges = np.sqrt(wn**2 + width**2 / 4) + np.array([-0.5, 0.5]) * width
    k = wn / np.tan(wn * DT / 2)
    digital_edges = 2 / DT * np.arctan(edges / k)
    np.testing.assert_allclose(np.abs(response(notch, digital_edges)[0]), np.sqrt(0.5), rtol=1e-9)
    assert np.all(np.abs(digital_edges - edges) < 0.15 * width)
    # without pre-warping the bilinear transform moves the notch below its centre
    assert abs(response(NotchFilter(wn, width, DT, prewarp=False), wn)[0, 0]) > 0.2


def test_derivative_is_the_backward_difference():
    theta = np.cumsum(np.random.default_rng(0).standard_normal((100, 2)), axis=0)
    derivative = NumericalDerivative(DT)
    raw = derivative.run(theta)
    np.testing.assert_allclose(raw[0], 0.0, atol=1e-10)  # previous sample set to theta[0]
    np.testing.assert_allclose(raw[1:], np.diff(theta, axis=0) / DT, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(derivative.discrete.b[0, 0, 0], [1 / DT, -1 / DT])
    np.testing.assert_allclose(derivative.discrete.a[0], [1.0, 0.0])
    state = derivative.reset([1.0, 2.0])
    np.testing.assert_allclose(derivative.step(state, np.array([1.001, 2.0])), [2.0, 0.0])


def test_per_motor_filters_equal_separate_ones():
    u = np.random.default_rng(1).standard_normal((300, 2))
    both = LowPassFilter([WC, 300.0], [0.7, 0.5], DT, prewarp=True).run(u)
    for m, (w, z) in enumerate(((WC, 0.7), (300.0, 0.5))):
        alone = LowPassFilter(w, z, DT, prewarp=True).run(u[:, m])
        np.testing.assert_allclose(both[:, m], alone[:, 0], rtol=1e-12, atol=1e-15)
