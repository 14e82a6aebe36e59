"""Loop margins and sensitivity (ddrobot.analysis): a textbook loop against its closed forms, the
project's broken loop against python-control's own feedback, and the delay margin against the
computation delay at which the linearized loop goes unstable."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from ddrobot import scenario as sc
from ddrobot.analysis import closed_loop_poles, linear_loop, loop_margins, loop_response

T = 5e-4  # s


def _integrator_with_delay(k: float, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space of the positive-feedback form used by loop_response: G = −L with
    L(z) = k T z^(-d) / (z − 1) (a discrete integrator behind a d-sample delay)."""
    n = 1 + d
    a = np.zeros((n, n))
    a[0, 0] = 1.0
    if d:
        a[0, -1] = k * T
    for j in range(1, d):
        a[j + 1, j] = 1.0
    b = np.zeros((n, 1))
    if d:
        b[1, 0] = 1.0
    else:
        b[0, 0] = k * T
    c = -np.eye(1, n)  # loop_response returns −C (zI − A)⁻¹ B
    return a, b, c


@pytest.mark.parametrize("k,d", [(100.0, 0), (100.0, 3), (400.0, 2)])
def test_margins_of_a_delayed_integrator_match_closed_forms(k: float, d: int) -> None:
    a, b, c = _integrator_with_delay(k, d)
    f = np.logspace(-1, np.log10(999.99), 20000)
    h = loop_response(a, b, c, T, 0, f)  # the helper returns −C (zI − A)⁻¹ B = L
    z = np.exp(2j * np.pi * f * T)
    np.testing.assert_allclose(h, k * T * z ** (-d) / (z - 1), rtol=1e-9)
    got = loop_margins(h, f)
    wc = (2 / T) * np.arcsin(k * T / 2)  # |L| = kT / (2 sin(ωT/2)) = 1
    pm = np.degrees(np.pi / 2 - wc * T / 2 - d * wc * T)
    assert got["gain_crossover_hz"] == pytest.approx(wc / (2 * np.pi), rel=2e-3)
    assert got["phase_deg"] == pytest.approx(pm, abs=0.05)
    assert got["delay_ms"] == pytest.approx(1e3 * np.radians(pm) / wc, rel=3e-3)
    if d:
        w180 = (np.pi / 2) / (T * (d + 0.5))  # ∠L = −π/2 − ωT/2 − dωT = −π
        gm = 2 * np.sin(w180 * T / 2) / (k * T)
        assert got["phase_crossover_hz"] == pytest.approx(w180 / (2 * np.pi), rel=2e-3)
        assert got["gain_db"] == pytest.approx(20 * np.log10(gm), abs=0.02)
    s = np.abs(1 / (1 + k * T * z ** (-d) / (z - 1)))
    assert got["sensitivity_peak_db"] == pytest.approx(20 * np.log10(s.max()), abs=1e-9)


@pytest.mark.parametrize(
    "feedback,flexible", [("model-correction", True), ("conventional", True), ("model-correction", False)]
)
def test_broken_loop_closed_by_python_control_has_the_loop_poles(feedback: str, flexible: bool) -> None:
    import control

    scenario = sc.resolve(sc.load(), {"controller.feedback": feedback, "plant.flex.enabled": flexible})
    a, b, c, dt = linear_loop(scenario)
    expected = np.sort_complex(closed_loop_poles(scenario))
    for motor in (0, 1):
        other = [1 - motor]
        loop = control.ss(a + b[:, other] @ c[other], b[:, [motor]], -c[[motor]], 0, dt)
        closed = control.feedback(loop, 1, sign=-1)
        # paired by nearest distance, not by sort order: a conjugate pair whose real parts agree to
        # the last bit sorts either way round
        got = closed.poles()
        assert len(got) == len(expected)
        rows, cols = linear_sum_assignment(np.abs(got[:, None] - expected[None, :]))
        np.testing.assert_allclose(got[rows], expected[cols], atol=1e-8)
        # and the sampled response is python-control's own evaluation of the same system
        # zI − A has condition numbers of 5e12-7e14 at these frequencies (the loop's
        # near-integrators): measured against a 40-digit evaluation (mpmath), python-control's is
        # up to 5e-7 off, loop_response at most 1.1e-12; hence 1e-6, python-control's accuracy.
        f = np.array([1.0, 12.0, 100.0, 330.0])
        h = loop_response(a, b, c, dt, motor, f)
        np.testing.assert_allclose(h, loop(np.exp(2j * np.pi * f * dt)).ravel(), rtol=1e-6)


def test_delay_margin_predicts_where_the_delayed_loop_goes_unstable() -> None:
    # the margin is that of a delay the servo does not know (its observers fed the last command's
    # v); a known, aligned delay also delays the observers' input (tests/test_indep_delay.py)
    scenario = sc.load(None, {"controller.observer.delay_aligned": False})
    a, b, c, dt = linear_loop(scenario)
    f = np.logspace(-1, np.log10(999.9), 3000)
    margin_ms = min(loop_margins(loop_response(a, b, c, dt, m, f), f)["delay_ms"] for m in (0, 1))
    predicted = margin_ms * 1e-3 / dt  # samples
    onset = next(
        d for d in range(1, 60)
        if np.abs(closed_loop_poles(sc.resolve(scenario, {"controller.delay_samples": d}))).max() > 1
    )  # fmt: skip
    # both motors are delayed at once in the loop, one at a time in the margin: onset a bit earlier
    assert 0.85 * predicted <= onset <= 1.05 * predicted, (onset, predicted)
    # and the nonlinear simulation (small load step at rest, Coulomb friction and ripple off) decays
    # below the onset and grows above it
    from ddrobot.simulation import simulate

    rest = {"trajectory.r_start": 0.45, "trajectory.r_end": 0.45, "trajectory.duration_s": 0.01,
            "trajectory.settle_s": 1.5, "plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0,
            "sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0,
            "plant.disturbance.load_torque": [0.01, 0.0]}  # fmt: skip
    growth = {}
    for d in (onset - 3, onset + 3):
        run = simulate(sc.resolve(scenario, {**rest, "controller.delay_samples": d})).timeseries
        twist = np.abs(run["twist.m1"].to_numpy() - run["twist.m1"].iloc[-1000:].mean())
        early, late = twist[1000:1500].max(), twist[-500:].max()  # 0.5-0.75 s against the last 0.25 s
        growth[d] = late / early
    assert growth[onset - 3] < 0.5 and growth[onset + 3] > 2, growth


def test_static_compliance_without_the_disturbance_observer_is_the_inverse_stiffness() -> None:
    """At rest a link-side load is held by the PD law on the rotor and the drive spring in series:
    θ_link = ((M̂ Kp)⁻¹ + K⁻¹) τ_load, with M̂ the controller's inertia at mid-stroke."""
    from ddrobot.analysis import compliance
    from ddrobot.simulation import build_plant, build_robot, build_servo

    scenario = sc.resolve(sc.load(), {"controller.dob.bandwidth_hz": 0.0})
    link = compliance(scenario, np.array([0.0]))["link"][0]
    plant = build_plant(scenario)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    theta0 = plant.model.inverse_kinematics(0.45, 0.0)
    m_hat = servo.motion.dynamics.mass_matrix(theta0)
    kp = np.diag(np.broadcast_to(servo.motion.gains.kp, (2,)))
    expected = np.linalg.inv(m_hat @ kp) + np.diag(1 / plant.flex.stiffness)
    np.testing.assert_allclose(link.real, expected, rtol=1e-8)
    assert np.abs(link.imag).max() < 1e-12
    # with the disturbance observer the low-frequency compliance falls towards zero (integral action)
    with_dob = compliance(sc.load(), np.array([1e-3, 1e-2]))["link"]
    assert np.abs(with_dob[0, 0, 0]) < np.abs(with_dob[1, 0, 0]) < expected[0, 0]


@pytest.mark.parametrize("feedback", ["model-correction", "observer"])  # conventional: linearly unstable
def test_load_step_of_the_linear_loop_matches_the_simulation_at_small_amplitude(feedback: str) -> None:
    from ddrobot.analysis import load_step
    from ddrobot.simulation import simulate

    rest = {"trajectory.r_start": 0.45, "trajectory.r_end": 0.45, "trajectory.duration_s": 0.01,
            "trajectory.settle_s": 0.3, "plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0,
            "sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0,
            "controller.feedback": feedback}  # fmt: skip
    scenario = sc.resolve(sc.load(), rest)
    linear = load_step(scenario, motor=0, duration_s=0.3)
    amplitude = 0.01  # N m: small, so the loop stays linear (Coulomb friction and ripple are off)
    run = simulate(sc.resolve(scenario, {"plant.disturbance.load_torque": [amplitude, 0.0]})).timeseries
    deviation = np.stack([run[f"theta_link.{m}"] - run[f"theta_link.{m}"].iloc[0] for m in ("m1", "m2")],
                         axis=1)  # fmt: skip
    n = len(linear["link"])
    np.testing.assert_allclose(deviation[:n] / amplitude, linear["link"], rtol=0,
                               atol=1e-4 * np.abs(linear["link"]).max())  # fmt: skip
    assert not linear["unstable"] and 0 < linear["peak_time_ms"] < 100 and linear["peak_wafer_m_per_nm"] > 0
    unstable = load_step(sc.resolve(scenario, {"controller.feedback": "conventional"}), duration_s=0.05)
    assert unstable["unstable"] and unstable["peak_wafer_m_per_nm"] is None


def test_upper_and_lower_gain_margins_of_the_conditionally_stable_loop() -> None:
    """Model correction crosses −180° twice per motor (below crossover and at the motor-side
    resonance): the gain may rise to the upper crossing's 1/|L| and fall to the lower one's. Both
    against a hand interpolation of the sampled phase crossings."""
    loop_a, loop_b, loop_c, dt = linear_loop(sc.load())
    f = np.logspace(-1, np.log10(999.9), 40000)
    for motor in (0, 1):
        h = loop_response(loop_a, loop_b, loop_c, dt, motor, f)
        got = loop_margins(h[::20], f[::20])  # 2000 points for the tool, 40 000 for the reference
        k = np.nonzero((np.sign(h.imag[:-1]) != np.sign(h.imag[1:])) & (h.real[:-1] < 0))[0]
        w = h.imag[k] / (h.imag[k] - h.imag[k + 1])  # linear interpolation of Im L = 0
        crossing_hz, gain = f[k] + w * (f[k + 1] - f[k]), np.abs(h[k] + w * (h[k + 1] - h[k]))
        upper = crossing_hz[gain < 1][np.argmax(gain[gain < 1])]
        lower = crossing_hz[gain > 1][np.argmin(gain[gain > 1])]
        assert got["gain_db"] == pytest.approx(-20 * np.log10(gain[gain < 1].max()), abs=0.05)
        assert got["phase_crossover_hz"] == pytest.approx(upper, rel=0.01)
        assert got["gain_reduction_db"] == pytest.approx(-20 * np.log10(gain[gain > 1].min()), abs=0.05)
        assert got["lower_phase_crossover_hz"] == pytest.approx(lower, rel=0.01)
        assert got["gain_db"] > 0 > got["gain_reduction_db"]


@pytest.mark.parametrize(
    "feedback,overrides",
    [
        ("model-correction", {}),
        ("conventional", {}),
        ("notch", {"plant.flex.frequency_hz": 15.0}),
        ("model-correction", {"controller.pd.bandwidth_hz": 20.0, "controller.delay_samples": 3}),
        ("raw", {"controller.observer.bandwidth_hz": 150.0}),
    ],
)
def test_frd_margins_equal_python_controls_stability_margins(feedback: str, overrides: dict) -> None:
    """ddrobot.margins reimplements python-control's frequency-response-data margins (for speed):
    every crossing it finds is python-control's, to rounding, on loops with several crossings."""
    import control

    from ddrobot.analysis import linear_system
    from ddrobot.margins import frd_margins

    loop = linear_system(sc.resolve(None, {"controller.feedback": feedback, **overrides}))
    f = np.logspace(-1, np.log10(0.4999 / loop.dt), 600)
    crossings = 0
    for m in range(loop.b.shape[1]):
        h = loop_response(loop.a, loop.b, loop.c, loop.dt, m, f)
        expected = control.stability_margins(control.frd(h, 2 * np.pi * f, dt=loop.dt), returnall=True)
        got = frd_margins(h, 2 * np.pi * f)
        for mine, theirs in zip(got, expected, strict=True):
            np.testing.assert_allclose(mine, np.atleast_1d(theirs), rtol=1e-12, atol=1e-12)
        crossings += len(got.w_c) + len(got.w_180)
    assert crossings >= 2  # the comparison is of crossings found, not of empty lists
