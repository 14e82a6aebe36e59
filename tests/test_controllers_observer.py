"""State observer (eq. 10): convergence rate, steady-state error under model error, start-up."""

import numpy as np
import pytest

from controllers import StateObserver

DT = 5e-4
WO = 2 * np.pi * 40


def local_peaks(x: np.ndarray, floor: float) -> np.ndarray:
    inner = (x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > floor)
    return np.flatnonzero(inner) + 1


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_error_decays_at_the_rate_set_by_the_observer_poles(zeta):
    # exact double integrator theta'' = v (v constant: theta quadratic, sampled exactly);
    # the observer starts wrong (angle off by 10 mrad, velocity off by 0.5 rad/s)
    t = np.arange(3000) * DT
    a = 2.0
    theta = 0.3 + 0.5 * t + 0.5 * a * t**2
    observer = StateObserver(WO, zeta, DT)
    out = observer.run(theta, np.full_like(t, a), observer.reset(0.31))
    for error in (out.velocity[:, 0] - (0.5 + a * t), out.angle[:, 0] - theta):
        mag = np.abs(error)
        peaks = local_peaks(mag, floor=1e-10 * mag.max())
        assert peaks.size >= 4
        # envelope of an underdamped pair: exp(-zeta wo t)
        slope = np.polyfit(t[peaks], np.log(mag[peaks]), 1)[0]
        assert slope == pytest.approx(-zeta * WO, rel=0.01)
        assert mag[-1] < 1e-9


def test_steady_state_error_under_a_constant_model_error():
    # true plant theta'' = v + d with d unknown to the observer. Error dynamics
    # (e1 = x1 - theta, e2 = x2 - dtheta): e1' = -2 zo wo e1 + e2, e2' = -wo^2 e1 - d, whose
    # equilibrium is e1 = -d / wo^2, e2 = -2 zo d / wo (the observer lags the true motion).
    wo = np.array([WO, 2 * np.pi * 25])
    zo = np.array([0.7, 0.4])
    d = np.array([3.0, -1.5])
    v = np.array([0.5, 0.0])
    t = np.arange(6000)[:, None] * DT
    theta = np.array([1.39, -1.39]) + 0.5 * (v + d) * t**2
    observer = StateObserver(wo, zo, DT)
    out = observer.run(theta, np.broadcast_to(v, theta.shape))
    np.testing.assert_allclose(out.angle[-1] - theta[-1], -d / wo**2, rtol=1e-6)
    np.testing.assert_allclose(out.velocity[-1] - (v + d) * t[-1], -2 * zo * d / wo, rtol=1e-6)


def test_reset_starts_at_the_measured_angle_without_transient():
    theta0 = np.array([1.390, -1.390])
    observer = StateObserver(WO, 0.7, DT)
    state = observer.reset(theta0)
    for _ in range(5):
        out = observer.step(state, theta0, np.zeros(2))
        np.testing.assert_allclose(out.angle, theta0, atol=1e-12)
        np.testing.assert_allclose(out.velocity, 0.0, atol=1e-9)
    # from rest at 0 rad the same reading is a 1.39 rad jump: hundreds of rad/s of velocity
    cold = observer.run(np.tile(theta0, (40, 1)), np.zeros((40, 2)), observer.reset(np.zeros(2)))
    assert np.all(np.abs(cold.velocity).max(axis=0) > 100.0)


def test_per_motor_parameters_equal_separate_observers():
    rng = np.random.default_rng(3)
    theta = np.cumsum(rng.standard_normal((200, 2)) * 1e-3, axis=0)
    v = rng.standard_normal((200, 2))
    both = StateObserver([WO, 100.0], [0.7, 0.9], DT).run(theta, v)
    for m, (w, z) in enumerate(((WO, 0.7), (100.0, 0.9))):
        alone = StateObserver(w, z, DT).run(theta[:, m], v[:, m])
        np.testing.assert_allclose(both.velocity[:, m], alone.velocity[:, 0], rtol=1e-12)
        np.testing.assert_allclose(both.angle[:, m], alone.angle[:, 0], rtol=1e-12)


def test_observer_matrices_are_eq_10_discretized():
    # the continuous design is recovered from the discrete response at the warped frequency
    observer = StateObserver(WO, 0.7, DT)
    w = 2 * np.pi * 30
    wa = 2 / DT * np.tan(w * DT / 2)
    A = np.array([[-2 * 0.7 * WO, 1], [-(WO**2), 0]])
    B = np.array([[2 * 0.7 * WO, 0], [WO**2, 1]])
    expected = np.linalg.solve(1j * wa * np.eye(2) - A, B)
    np.testing.assert_allclose(observer.discrete.frequency_response(w)[0, :, :, 0], expected)
