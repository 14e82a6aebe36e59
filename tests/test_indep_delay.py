"""The computation delay ``controller.delay_samples``, in the simulated loop and in the analysis.

- Time series: the applied torque is the commanded torque k ticks earlier (zeros before), on the
  default engine and on the scipy (python) reference engine. Sample for sample, so the transfer
  from commanded to applied torque is e^{-jωkT} (unit gain, phase -ωkT) by algebra: no separate
  frequency-domain test of the logs.
- analysis.py models the delay only as a shift register inside ``closed_loop_poles`` (there is no
  frequency response of the delay itself). Its predictions are checked against the simulated
  nonlinear loop (at rest at mid-stroke, small move, Coulomb friction and ripple off): decay rate
  of the free response, the frequency and decay of a lightly damped delay-induced mode, and the
  instability it predicts beyond ~17 ticks.
- ``estimator_response`` hard-codes a one-tick delay e^{-jωT} for v_prev: checked against the
  estimator stepped in time on sampled sinusoids.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddrobot import scenario as sc
from ddrobot.analysis import closed_loop_poles, estimator_response
from ddrobot.simulation import build_robot, build_servo, simulate

FS = 2000.0  # controller.rate_hz default
SHORT = {
    "trajectory.duration_s": 0.2,
    "trajectory.settle_s": 0.05,
    "sensor.counts_per_rev": 0,
    "sensor.noise_counts": 0.0,
}
SCIPY = {"sim.integrator": "ode:dop853"}


def short_run(k: int, extra: dict):
    s = sc.resolve(None, {**SHORT, "controller.delay_samples": k, **extra})
    assert s["controller"]["rate_hz"] == FS and s["plant"]["current_loop_lag_s"] == 0.0
    frame = simulate(s).timeseries
    limit = np.array(s["plant"]["torque_limit"])
    tau = np.column_stack([frame[f"tau.m{i}"] for i in (1, 2)])
    applied = np.column_stack([frame[f"tau_applied.m{i}"] for i in (1, 2)])
    return tau, applied, limit


@pytest.mark.parametrize(
    ("k", "extra"), [(0, {}), (1, {}), (3, {}), (7, {}), (0, SCIPY), (3, SCIPY)], ids=str
)
def test_applied_torque_is_the_command_k_ticks_earlier(k, extra):
    tau, applied, limit = short_run(k, extra)
    assert len(tau) == 501 and np.all(np.isfinite(tau))
    np.testing.assert_array_equal(applied[:k], 0.0)  # the delay line starts empty
    np.testing.assert_array_equal(applied[k:], np.clip(tau[: len(tau) - k], -limit, limit))
    assert np.max(np.abs(applied)) > 1.0  # a real move, not an all-zero log


def test_delay_changes_the_loop():
    tau0, _, _ = short_run(0, {})
    tau3, _, _ = short_run(3, {})
    # the first commands see the same (undisturbed) plant; later ones react to the late torque
    np.testing.assert_allclose(tau0[:2], tau3[:2], rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(tau0 - tau3)) > 0.1


# ---------------------------------------------------------------- analysis.closed_loop_poles

QUIET = {
    "trajectory.duration_s": 0.1,
    "trajectory.r_start": 0.449,  # 2 mm around mid-stroke: the linearization point
    "trajectory.r_end": 0.451,
    "sensor.counts_per_rev": 0,
    "sensor.noise_counts": 0.0,
    "plant.friction.coulomb": 0.0,  # not in the linear model
    "plant.ripple.amplitude": 0.0,
}


def quiet_run(k: int, settle: float):
    s = sc.resolve(None, {**QUIET, "trajectory.settle_s": settle, "controller.delay_samples": k})
    run = simulate(s)
    f = run.timeseries
    t = f["t"].to_numpy()
    err = np.column_stack([(f[f"theta_ref.m{i}"] - f[f"theta_rotor.m{i}"]).to_numpy() for i in (1, 2)])
    tau = f["tau.m1"].to_numpy()
    return s, run, t, err, tau


@pytest.mark.parametrize("k", [4, 5])  # (at 2 ticks three poles within 4 % of each other blur the fit)
def test_decay_rate_of_the_free_response_matches_the_predicted_spectral_radius(k):
    s, run, t, err, _ = quiet_run(k, 0.9)
    assert not run.metrics["diverged"]
    radius = np.max(np.abs(closed_loop_poles(s)))
    predicted = FS * np.log(radius)  # 1/s: the slowest pole's envelope e^{σt}, σ = ln|z|/T
    after = t >= 0.2
    measured = np.polyfit(t[after], np.log(np.linalg.norm(err[after], axis=1)), 1)[0]
    assert measured == pytest.approx(predicted, rel=0.03)


def test_delay_induced_95_hz_mode_grows_in_the_simulation():
    # with 6 ticks (3 ms) the analysis predicts a loop mode near 95 Hz growing slowly (the observer
    # gets the v of the torque the plant receives, so the delay is not compensated); after the
    # 10 Hz response has decayed, it is what is left of the simulated torque
    s, run, t, _, tau = quiet_run(6, 1.9)
    z = closed_loop_poles(s)
    slow = z[np.argmax(np.abs(z))]
    f_pred = abs(np.angle(slow)) * FS / (2 * np.pi)
    sigma_pred = FS * np.log(abs(slow))
    assert 85 < f_pred < 105 and 0 < sigma_pred < 6
    late = (t >= 1.0) & (t < 2.0)
    seg = tau[late] - tau[late].mean()
    spec = np.abs(np.fft.rfft(seg * np.hanning(len(seg)), 32 * len(seg)))
    freq = np.fft.rfftfreq(32 * len(seg), 1 / FS)
    assert freq[np.argmax(spec)] == pytest.approx(f_pred, rel=5e-3)
    first, second = (np.max(np.abs(tau[(t >= a) & (t < a + 0.5)])) for a in (1.0, 1.5))
    assert np.log(second / first) / 0.5 == pytest.approx(sigma_pred, rel=0.25)


def test_predicted_instability_beyond_the_delay_margin_shows_in_the_simulation():
    stable, unstable = 5, 8
    for k, expect in ((stable, True), (unstable, False)):  # the analysis' margin is ~5-6 ticks
        s = sc.resolve(None, {**QUIET, "controller.delay_samples": k})
        assert bool(np.max(np.abs(closed_loop_poles(s))) < 1) is expect, k
    _, run, t, err, tau = quiet_run(unstable, 0.6)
    after = np.abs(err[(t >= 0.1) & (t < 0.15)]).max()
    end = np.abs(err[t >= 0.55]).max()
    assert end > 3 * after  # grows instead of decaying ...
    sat = run.timeseries["saturated.m1"].to_numpy().astype(bool)
    assert sat[t >= 0.3].any()  # ... until the 30 N m limit holds it in a limit cycle
    _, _, t, err, _ = quiet_run(stable, 0.6)
    assert np.abs(err[t >= 0.55]).max() < 0.1 * np.abs(err[(t >= 0.1) & (t < 0.15)]).max()


# ---------------------------------------------------------------- analysis.estimator_response


@pytest.mark.parametrize("case", ["exact", "model_error"])
def test_estimator_response_matches_stepping_on_sampled_sinusoids(case):
    scenario = sc.resolve()
    freqs = np.array([2.0, 20.0, 80.0])
    resp = estimator_response(scenario, freqs)
    rho = np.ones(2) if case == "exact" else np.asarray(resp["model_ratio"])
    estimator = build_servo(scenario, build_robot(scenario, controller=True)).estimator
    n = np.arange(6000)
    for i, f_hz in enumerate(freqs):
        w = 2 * np.pi * f_hz
        phasor = np.exp(1j * w * n / FS)  # true velocity V = 1 at the sample instants
        theta = np.real(phasor / (1j * w))[:, None] * np.ones(2)
        previous = np.exp(1j * w * (n - 1) / FS)  # v of the previous tick: e^{-jωT} by construction
        v_prev = np.real(1j * w * previous)[:, None] * rho
        out = estimator.run(theta, v_prev)
        tail = slice(4000, None)  # after the start-up transient (slowest pole ~ 8 Hz)
        basis = np.column_stack([np.cos(w * n[tail] / FS), -np.sin(w * n[tail] / FS)])
        for name in ("raw", "filtered", "observed", "synthetic", "notch"):
            for motor in range(2):
                series = getattr(out, name)[tail, motor]
                (re, im), *_ = np.linalg.lstsq(basis, series, rcond=None)
                expected = resp[case][name][motor][i]
                assert re + 1j * im == pytest.approx(expected, rel=1e-6, abs=1e-8), (name, motor, f_hz)
