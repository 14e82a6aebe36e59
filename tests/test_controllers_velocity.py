"""Velocity estimators: synthetic velocity accuracy, composition, feedback selection, start-up."""

import numpy as np
import pytest

from controllers import (
    FEEDBACK_VARIANTS,
    LowPassFilter,
    NotchFilter,
    NumericalDerivative,
    StateObserver,
    VelocityEstimator,
)

DT = 5e-4
OBSERVER = StateObserver(2 * np.pi * 40, 0.7, DT)
LOWPASS = LowPassFilter(2 * np.pi * 20, 0.7, DT)
NOTCH = NotchFilter(2 * np.pi * 330, 2 * np.pi * 100, DT)
THETA0 = np.array([1.390, -1.390])


def double_integrator(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact samples of theta'' = v with v[k] held over [t_k, t_k+1): (theta, dtheta)."""
    theta, dtheta = np.empty_like(v), np.empty_like(v)
    theta[0], dtheta[0] = THETA0, 0.0
    for k in range(1, len(v)):
        theta[k] = theta[k - 1] + dtheta[k - 1] * DT + 0.5 * v[k - 1] * DT**2
        dtheta[k] = dtheta[k - 1] + v[k - 1] * DT
    return theta, dtheta


def test_synthetic_velocity_has_only_the_half_sample_delay_of_the_derivative():
    # exact observer model (theta'' = v), no noise: the synthetic velocity keeps the raw
    # velocity's error, the backward difference's half-sample delay |theta''| dt / 2, and none
    # of the low-pass filter's lag
    t = np.arange(4000) * DT
    v = 20.0 * np.sin(2 * np.pi * 1.5 * t)[:, None] * np.array([1.0, -0.7])
    theta, dtheta = double_integrator(v)
    v_prev = np.vstack((np.zeros((1, 2)), v[:-1]))
    est = VelocityEstimator(OBSERVER, LOWPASS).run(theta, v_prev)
    half_sample = np.abs(v).max(axis=0) * DT / 2
    synthetic_error = np.abs(est.synthetic - dtheta).max(axis=0)
    filtered_error = np.abs(est.filtered - dtheta).max(axis=0)
    assert np.all(synthetic_error <= 1.001 * half_sample)
    assert np.all(filtered_error > 20 * synthetic_error)
    # the raw error is exactly that delay: raw_k = dtheta_k - v_{k-1} dt / 2
    np.testing.assert_allclose(est.raw[1:], dtheta[1:] - v[:-1] * DT / 2, atol=1e-9)


def test_estimator_equals_its_blocks_stepped_separately():
    rng = np.random.default_rng(11)
    t = np.arange(1500) * DT
    counts = 2 * np.pi / 2**18
    smooth = THETA0 + np.outer(np.sin(2 * np.pi * 2 * t), [0.5, -0.3])
    theta = np.round((smooth + rng.normal(0, 0.5 * counts, smooth.shape)) / counts) * counts
    v_prev = rng.standard_normal(theta.shape) * 10
    est = VelocityEstimator(OBSERVER, LOWPASS, "notch", NOTCH).run(theta, v_prev)

    raw = NumericalDerivative(DT).run(theta)
    observed = OBSERVER.run(theta, v_prev).velocity
    zero = LOWPASS.reset(np.zeros(2))
    filtered = LOWPASS.run(raw, zero)
    synthetic = observed + LOWPASS.run(raw - observed, LOWPASS.reset(np.zeros(2)))
    notch = LOWPASS.run(NOTCH.run(raw, NOTCH.reset(np.zeros(2))), LOWPASS.reset(np.zeros(2)))
    for name, ref in (
        ("raw", raw),
        ("filtered", filtered),
        ("observed", observed),
        ("synthetic", synthetic),
        ("notch", notch),
    ):
        np.testing.assert_allclose(getattr(est, name), ref, atol=1e-8, err_msg=name)
    np.testing.assert_array_equal(est.feedback, est.notch)


@pytest.mark.parametrize(
    ("feedback", "field"),
    [
        ("raw", "raw"),
        ("conventional", "filtered"),
        ("observer", "observed"),
        ("model-correction", "synthetic"),
        ("notch", "notch"),
    ],
)
def test_feedback_selects_the_named_estimate(feedback, field):
    rng = np.random.default_rng(12)
    theta = THETA0 + np.cumsum(rng.standard_normal((200, 2)) * 1e-4, axis=0)
    est = VelocityEstimator(OBSERVER, LOWPASS, feedback, NOTCH).run(theta, np.zeros((200, 2)))
    np.testing.assert_array_equal(est.feedback, getattr(est, field))
    others = [f for f in ("raw", "filtered", "observed", "synthetic", "notch") if f != field]
    assert all(np.abs(getattr(est, f) - est.feedback).max() > 1e-6 for f in others)


def test_notch_estimate_is_nan_without_a_notch_filter():
    estimator = VelocityEstimator(OBSERVER, LOWPASS)
    out = estimator.step(estimator.reset(THETA0), THETA0, np.zeros(2))
    assert out.notch.shape == (2,)
    assert np.all(np.isnan(out.notch))
    assert np.all(np.isfinite(out.synthetic))


def test_reset_at_the_measured_angle_gives_no_start_up_transient():
    estimator = VelocityEstimator(OBSERVER, LOWPASS, notch=NOTCH)
    theta = np.tile(THETA0, (100, 1))
    est = estimator.run(theta, np.zeros_like(theta), estimator.reset(THETA0))
    for field in est._fields:
        np.testing.assert_allclose(getattr(est, field), 0.0, atol=1e-9, err_msg=field)
    # from rest at 0 rad the first reading is a 1.39 rad jump: 2780 rad/s of raw velocity
    cold = estimator.step(estimator.reset(np.zeros(2)), THETA0, np.zeros(2))
    np.testing.assert_allclose(np.abs(cold.raw), 1.39 / DT)


def test_unknown_feedback_names_the_allowed_variants():
    with pytest.raises(
        ValueError,
        match="feedback must be one of " + ", ".join(FEEDBACK_VARIANTS) + ", got 'derivative'",
    ):
        VelocityEstimator(OBSERVER, LOWPASS, "derivative")
    with pytest.raises(ValueError, match="feedback 'notch' needs a notch filter"):
        VelocityEstimator(OBSERVER, LOWPASS, "notch")


def test_blocks_must_share_the_sampling_period():
    with pytest.raises(ValueError, match=r"lowpass.dt must equal observer.dt = 0.0005 s, got 0.001"):
        VelocityEstimator(OBSERVER, LowPassFilter(2 * np.pi * 20, 0.7, 1e-3))


def _numeric_wiring(width, *rows):
    matrix = np.zeros((len(rows), width))
    for i, row in enumerate(rows):
        for j, gain in row.items():
            matrix[i, j] = gain
    return matrix


@pytest.mark.parametrize("notch", [None, NOTCH])
def test_named_wiring_gives_the_same_system_as_the_numbered_wiring(notch):
    # the interconnection as first written, by signal number: 0 theta, 1 v_prev, 2 raw, 3 F raw,
    # 4 x1, 5 x2, 6 F (raw - x2), 7 N raw, 8 F N raw
    from controllers.discretize import connect

    est = VelocityEstimator(OBSERVER, LOWPASS, notch=notch)
    lowpass = LOWPASS.discrete
    systems = [NumericalDerivative(DT).discrete, lowpass, OBSERVER.discrete, lowpass]
    inputs = [
        _numeric_wiring(2, {0: 1}),
        _numeric_wiring(3, {2: 1}),
        _numeric_wiring(4, {0: 1}, {1: 1}),
        _numeric_wiring(6, {2: 1, 5: -1}),
    ]
    outputs = [{2: 1}, {3: 1}, {5: 1}, {5: 1, 6: 1}]
    if notch is not None:
        systems += [notch.discrete, lowpass]
        inputs += [_numeric_wiring(7, {2: 1}), _numeric_wiring(8, {7: 1})]
        outputs.append({8: 1})
    width = 2 + sum(s.ny for s in systems)
    old = connect(systems, inputs, _numeric_wiring(width, *outputs), nu=2)
    for name in ("Ad", "Bd", "Cd", "Dd", "_S"):
        new, ref = getattr(est.discrete, name), getattr(old, name)
        assert new.shape == ref.shape and np.array_equal(new, ref), name


def test_connection_table_names_the_model_correction_junction():
    table = VelocityEstimator(OBSERVER, LOWPASS, notch=NOTCH).connection_table()
    assert table.signals == (
        "theta", "v_prev", "raw", "F_raw", "x1", "x2", "F_raw_minus_x2", "N_raw", "F_N_raw"
    )
    rows = {(row.block, row.input): row for row in table}
    assert rows["filter F (correction)", "u"].sources == (("raw", 1), ("x2", -1))
    assert rows["filter F (correction)", "u"].expression == "raw - x2"
    assert rows["output", "synthetic"].expression == "x2 + F_raw_minus_x2"
    assert rows["observer", "v"].sources == (("v_prev", 1),)
    outputs = [row.input for row in table if row.block == "output"]
    assert outputs == ["raw", "filtered", "observed", "synthetic", "notch"]
    text = str(table)
    assert "raw - x2" in text and "x2 + F_raw_minus_x2" in text and text.startswith("block")
    assert len(VelocityEstimator(OBSERVER, LOWPASS).connection_table()) == len(table) - 3

