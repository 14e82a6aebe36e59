"""Computed-torque motion controller and the servo composition, with duck-typed dynamics."""

import numpy as np
import pytest

from controllers import (
    DisturbanceObserver,
    Gains,
    LowPassFilter,
    MotionController,
    ServoController,
    StateObserver,
    VelocityEstimator,
)

DT = 5e-4
WN = 2 * np.pi * 8
COUPLED = np.array([[2.0, 0.8], [0.8, 3.0]])


class ConstantInertia:
    """Duck-typed dynamics: constant M and a velocity-dependent bias h = k * dtheta^2."""

    def __init__(self, mass, bias_gain=(0.0, 0.0)):
        self.mass = np.asarray(mass, dtype=float)
        self.bias_gain = np.asarray(bias_gain, dtype=float)

    def mass_matrix(self, theta):
        return self.mass

    def bias(self, theta, dtheta):
        return self.bias_gain * dtheta[::-1] ** 2


def test_gains_from_bandwidth():
    gains = Gains.from_bandwidth([WN, 2 * WN], [1.0, 0.5])
    np.testing.assert_allclose(gains.kp, [WN**2, 4 * WN**2])
    np.testing.assert_allclose(gains.kd, [2 * WN, 2 * WN])


def test_computed_torque_reduces_the_plant_to_unit_inertias():
    dynamics = ConstantInertia(COUPLED, bias_gain=(0.3, -0.2))
    controller = MotionController(dynamics, Gains([100.0, 50.0], [20.0, 10.0]))
    rng = np.random.default_rng(0)
    for _ in range(5):
        theta, dtheta, ref, dref, ddref = rng.standard_normal((5, 2))
        out = controller.step(controller.reset(np.zeros(2)), theta, dtheta, ref, dref, ddref)
        expected_v = ddref + [100.0, 50.0] * (ref - theta) + [20.0, 10.0] * (dref - dtheta)
        np.testing.assert_allclose(out.v, expected_v)
        # the plant M theta'' + h = tau accelerates exactly at v
        acc = np.linalg.solve(COUPLED, out.tau - dynamics.bias(theta, dtheta))
        np.testing.assert_allclose(acc, expected_v, rtol=1e-12, atol=1e-12)


def simulate_regulation(controller, mass, theta0, steps=400):
    """theta_r = 0; plant M theta'' = tau with exact sampled velocity, torque held per tick."""
    state = controller.reset(np.zeros(2))
    theta, dtheta, zero = np.array(theta0, dtype=float), np.zeros(2), np.zeros(2)
    history = []
    for _ in range(steps):
        out = controller.step(state, theta, dtheta, zero, zero, zero)
        acc = np.linalg.solve(mass, out.tau)
        theta, dtheta = theta + dtheta * DT + 0.5 * acc * DT**2, dtheta + acc * DT
        history.append(theta)
    return np.array(history)


def test_coupled_inertia_is_decoupled():
    gains = Gains.from_bandwidth(WN, 1.0)
    coupled = simulate_regulation(MotionController(ConstantInertia(COUPLED), gains), COUPLED, [0.01, 0.0])
    unit = simulate_regulation(MotionController(ConstantInertia(np.eye(2)), gains), np.eye(2), [0.01, 0.0])
    np.testing.assert_allclose(coupled[:, 1], 0.0, atol=1e-15)  # motor 2 never feels motor 1
    np.testing.assert_allclose(coupled, unit, rtol=1e-9, atol=1e-15)
    # a plain PD on the coupled plant (model = identity) does disturb motor 2
    plain = simulate_regulation(MotionController(ConstantInertia(np.eye(2)), gains), COUPLED, [0.01, 0.0])
    assert np.abs(plain[:, 1]).max() > 1e-4


def test_torque_saturation_clips_and_reports_a_consistent_v():
    dynamics = ConstantInertia(COUPLED, bias_gain=(0.3, -0.2))
    controller = MotionController(dynamics, Gains(1e4, 100.0), torque_limit=[5.0, 1e3])
    theta, dtheta = np.zeros(2), np.array([0.5, 1.0])
    out = controller.step(
        controller.reset(np.zeros(2)),
        theta,
        dtheta,
        np.array([0.1, 0.001]),
        np.zeros(2),
        np.zeros(2),
    )
    np.testing.assert_array_equal(out.saturated, [True, False])
    assert out.tau[0] == 5.0 and abs(out.tau[1]) < 1e3
    np.testing.assert_allclose(COUPLED @ out.v + dynamics.bias(theta, dtheta), out.tau)


def test_disturbance_observer_receives_the_previous_v():
    dob = DisturbanceObserver(2 * np.pi * 5, DT)
    controller = MotionController(ConstantInertia(COUPLED), Gains.from_bandwidth(WN), dob)
    state = controller.reset(np.zeros(2))
    reference = dob.reset(np.zeros(2))
    rng = np.random.default_rng(1)
    v_prev = np.zeros(2)
    for _ in range(10):
        theta, dtheta, ref = rng.standard_normal((3, 2))
        out = controller.step(state, theta, dtheta, ref, np.zeros(2), np.zeros(2))
        np.testing.assert_allclose(out.d_hat, dob.step(reference, dtheta, v_prev))
        np.testing.assert_array_equal(state.v_prev, out.v)
        v_prev = out.v


def test_negative_torque_limit_is_rejected():
    with pytest.raises(ValueError, match=r"MotionController: torque_limit must be > 0 N m.*-1"):
        MotionController(ConstantInertia(COUPLED), Gains(1.0, 1.0), torque_limit=[-1.0, 2.0])


def make_servo(feedback):
    estimator = VelocityEstimator(
        StateObserver(2 * np.pi * 40, 0.7, DT), LowPassFilter(2 * np.pi * 20, 0.7, DT), feedback
    )
    motion = MotionController(
        ConstantInertia(COUPLED),
        Gains.from_bandwidth(WN, 1.0),
        DisturbanceObserver(2 * np.pi * 5, DT),
    )
    return ServoController(estimator, motion)


def test_servo_starts_at_the_measured_angle_without_a_kick():
    servo = make_servo("model-correction")
    theta0 = np.array([1.390, -1.390])
    state = servo.reset(theta0)
    for _ in range(20):
        out = servo.step(state, theta0, theta0, np.zeros(2), np.zeros(2))
        np.testing.assert_allclose(out.tau, 0.0, atol=1e-8)


def test_servo_tracks_a_move_and_rejects_a_load_on_a_quantized_encoder():
    # plant = the controller's model (coupled constant inertia) plus a constant load torque
    servo = make_servo("model-correction")
    counts = 2 * np.pi / 2**18
    t = np.arange(int(2.0 / DT)) * DT
    s = np.clip(t, 0.0, 1.0)  # minimum-jerk move of (1, -0.5) rad over 1 s, then hold
    shape = np.array([1.0, -0.5])
    ref = 1.39 + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, shape)
    dref = np.outer((30 * s**2 - 60 * s**3 + 30 * s**4) * (t < 1), shape)
    ddref = np.outer((60 * s - 180 * s**2 + 120 * s**3) * (t < 1), shape)
    load = np.array([0.5, -0.3])
    theta, dtheta = ref[0].copy(), np.zeros(2)
    state = servo.reset(theta)
    error, d_hat = np.empty_like(ref), np.empty_like(ref)
    for k in range(len(t)):
        out = servo.step(state, np.round(theta / counts) * counts, ref[k], dref[k], ddref[k])
        acc = np.linalg.solve(COUPLED, out.tau + load)
        error[k], d_hat[k] = ref[k] - theta, out.d_hat
        theta, dtheta = theta + dtheta * DT + 0.5 * acc * DT**2, dtheta + acc * DT
    assert np.abs(error).max() < 1e-4  # during the move, the load acting from t = 0
    assert np.abs(error[-200:]).max() < counts  # settled to within one encoder count
    # the lumped disturbance in theta'' = v + d is M^-1 load (quantization noise averaged out)
    np.testing.assert_allclose(d_hat[-400:].mean(axis=0), np.linalg.solve(COUPLED, load), rtol=0.02)


def test_servo_output_carries_all_estimates_and_the_feedback():
    servo = make_servo("observer")
    theta = np.array([0.1, 0.2])
    state = servo.reset(theta)
    out = servo.step(state, theta + 1e-4, theta, np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(out.velocity.feedback, out.velocity.observed)
    assert set(out.velocity._fields) == {
        "raw",
        "filtered",
        "observed",
        "synthetic",
        "notch",
        "feedback",
    }
