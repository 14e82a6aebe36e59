"""Disturbance observer: load rejection under PD, estimate dynamics, disabling."""

import numpy as np
import pytest

from controllers import DisturbanceObserver, Gains, MotionController

DT = 5e-4
WN = 2 * np.pi * 8
WQ = 2 * np.pi * 5


class UnitInertia:
    """Duck-typed dynamics of two decoupled unit inertias: M = I, h = 0."""

    def mass_matrix(self, theta):
        return np.eye(2)

    def bias(self, theta, dtheta):
        return np.zeros(2)


def pd_regulation(dob, load, seconds=4.0):
    """Hold theta_r = 0 on theta'' = tau + load, the plant integrated exactly (torque held)."""
    controller = MotionController(UnitInertia(), Gains.from_bandwidth(WN, 1.0), dob)
    state = controller.reset(np.zeros(2))
    theta, dtheta, zero = np.zeros(2), np.zeros(2), np.zeros(2)
    for _ in range(int(seconds / DT)):
        out = controller.step(state, theta, dtheta, zero, zero, zero)
        acc = out.tau + load
        theta, dtheta = theta + dtheta * DT + 0.5 * acc * DT**2, dtheta + acc * DT
    return theta, out


def test_pd_alone_leaves_the_static_error_d_over_kp():
    load = np.array([-5.0, 3.0])
    theta, out = pd_regulation(None, load)
    np.testing.assert_allclose(theta, load / WN**2, rtol=1e-6)
    np.testing.assert_array_equal(out.d_hat, 0.0)


def test_disturbance_observer_removes_the_static_error():
    load = np.array([-5.0, 3.0])
    theta, out = pd_regulation(DisturbanceObserver(WQ, DT), load)
    assert np.all(np.abs(theta) < 1e-6 * np.abs(load / WN**2))
    np.testing.assert_allclose(out.d_hat, load, rtol=1e-6)


def test_estimate_follows_the_first_order_q_filter():
    # theta'' = v + d with v = 0 and a step d from t = 0: d_hat = d (1 - exp(-wq t))
    t = np.arange(2000) * DT
    d = 4.0
    dob = DisturbanceObserver(WQ, DT)
    d_hat = dob.run(d * t, np.zeros_like(t), dob.reset(0.0))[:, 0]
    np.testing.assert_allclose(d_hat, d * (1 - np.exp(-WQ * t)), atol=1e-4 * d)


def test_estimate_ignores_the_commanded_acceleration():
    # the motion v caused is not a disturbance: theta'' = v exactly gives d_hat = 0
    rng = np.random.default_rng(2)
    v_prev = rng.standard_normal((500, 2))
    velocity = np.cumsum(v_prev, axis=0) * DT  # velocity at tick k after v_{k-1}
    bandwidth = np.array([WQ, 3 * WQ])
    dob = DisturbanceObserver(bandwidth, DT)
    d_hat = dob.run(velocity, v_prev, dob.reset(np.zeros(2)))
    # the bilinear form averages successive samples where the plant held v: a residue of
    # order wq dt |v|, against |v| ~ 1 if v were taken as a disturbance
    peak = np.abs(d_hat).max(axis=0)
    assert np.all(peak < 3 * bandwidth * DT * np.abs(v_prev).max())
    assert np.all(peak > 0)  # a real estimator, not a disabled one


def test_zero_bandwidth_disables_the_observer():
    rng = np.random.default_rng(5)
    velocity, v_prev = rng.standard_normal((2, 300, 2))
    d_hat = DisturbanceObserver([0.0, WQ], DT).run(velocity, v_prev)
    np.testing.assert_array_equal(d_hat[:, 0], 0.0)
    assert np.abs(d_hat[:, 1]).max() > 1.0


def test_reset_starts_with_a_zero_estimate_at_a_constant_velocity():
    dob = DisturbanceObserver(WQ, DT)
    state = dob.reset([0.7, -0.2])
    for _ in range(5):
        np.testing.assert_allclose(dob.step(state, np.array([0.7, -0.2]), np.zeros(2)), 0.0, atol=1e-12)


def test_negative_bandwidth_is_rejected():
    with pytest.raises(ValueError, match=r"DisturbanceObserver: bandwidth must be >= 0 rad/s"):
        DisturbanceObserver(-1.0, DT)
