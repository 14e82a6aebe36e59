"""compute_metrics on hand-built logs whose answers are known in closed form.

Every array here is written by hand (sines of known amplitude sampled over whole periods, decays
with known band-entry times, boolean masks of known size); the expected values come from the
formulas, not from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddrobot.metrics import (
    MOVE_AND_SETTLE_BAND_M,
    SETTLE_BAND_M,
    compute_metrics,
    rigid_velocity,
)

DT = 1e-3
N = 2000  # 2 s: 10 whole periods of 5 Hz, 100 of 50 Hz
T = np.arange(N) * DT
G = 9.80665


def sine(amplitude: float, hz: float) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * hz * T)


def base_log(**changes: np.ndarray) -> dict[str, np.ndarray]:
    """A log of 2 motors; every signal has a closed-form RMS / peak."""
    a1, a2 = 2e-3, 5e-4  # tracking-error amplitudes, rad
    offset = np.column_stack([0.3 + 0.1 * T, -0.2 * T])  # common to ref and rotor: cancels
    log = {
        "t": T.copy(),
        "theta_ref": offset + np.column_stack([sine(a1, 5.0), sine(a2, 5.0)]),
        "theta_rotor": offset.copy(),
        "dtheta_rotor": np.full((N, 2), 0.7),  # constant: its rigid part is itself
        "tau": np.column_stack([1.5 + sine(2.0, 5.0), np.where(np.arange(N) % 2 == 0, 3.0, -3.0)]),
        "saturated": np.zeros((N, 2), dtype=bool),
        "twist": np.column_stack([sine(4e-4, 50.0), -sine(1e-4, 5.0)]),
        "wafer_distance": np.full(N, 1e-3),
        "wafer_error": 3e-5 + sine(1e-5, 5.0),
        "wafer_acc": 1.0 + sine(1.5, 5.0),  # peak 2.5 m/s² < 0.3 g
    }
    alternating = np.where(np.arange(N) % 2 == 0, 1.0, -1.0)[:, None]
    log["velocity_raw"] = log["dtheta_rotor"] + np.array([0.02, 0.05]) * alternating
    log["velocity_filtered"] = log["dtheta_rotor"] + np.column_stack([sine(0.01, 5.0), sine(0.03, 50.0)])
    log["velocity_observed"] = log["dtheta_rotor"].copy()
    log["velocity_synthetic"] = log["dtheta_rotor"] + 0.004  # a constant bias
    log["velocity_notch"] = np.full((N, 2), np.nan)  # no notch configured
    log.update(changes)
    return log


def test_rms_and_peak_of_sines_squares_and_constants():
    m = compute_metrics(base_log(), move_end_s=1.0, wafer_friction=0.3)
    # sin sampled over whole periods: mean of sin² is exactly 1/2 → RMS = A/√2; the peak sample
    # sits on the crest (5 Hz at 1 kHz: sample 50 is sin(π/2))
    np.testing.assert_allclose(m["tracking_error_rms"], [2e-3 / np.sqrt(2), 5e-4 / np.sqrt(2)], rtol=1e-12)
    np.testing.assert_allclose(m["tracking_error_peak"], [2e-3, 5e-4], rtol=1e-12)
    # offset + sine: RMS² = c² + A²/2; a ±3 square wave: RMS = peak = 3
    np.testing.assert_allclose(m["rms_torque"], [np.sqrt(1.5**2 + 2.0**2 / 2), 3.0], rtol=1e-12)
    np.testing.assert_allclose(m["peak_torque"], [3.5, 3.0], rtol=1e-12)
    np.testing.assert_allclose(m["peak_twist_rad"], [4e-4, 1e-4], rtol=1e-12)
    assert m["wafer_error_peak_m"] == pytest.approx(4e-5, rel=1e-12)
    assert m["wafer_error_rms_m"] == pytest.approx(np.sqrt(3e-5**2 + 1e-5**2 / 2), rel=1e-12)


def test_velocity_error_rms_per_estimate_and_missing_estimates_dropped():
    m = compute_metrics(base_log(), move_end_s=1.0, wafer_friction=0.3)
    expected = {
        "raw": [0.02, 0.05],  # ±s alternating: RMS s
        "filtered": [0.01 / np.sqrt(2), 0.03 / np.sqrt(2)],
        "observed": [0.0, 0.0],
        "synthetic": [0.004, 0.004],
    }
    assert set(m["velocity_error_rms"]) == set(expected)  # notch is NaN: left out
    assert set(m["velocity_error_rms_rigid"]) == set(expected)
    for name, value in expected.items():
        np.testing.assert_allclose(m["velocity_error_rms"][name], value, rtol=1e-9, atol=1e-12)
        # the rotor velocity is constant, so its rigid (low-passed) part is the same constant
        np.testing.assert_allclose(m["velocity_error_rms_rigid"][name], value, rtol=1e-6, atol=1e-9)


def test_rigid_velocity_keeps_the_slow_part_and_drops_a_400_hz_mode():
    # 4th-order Butterworth at 100 Hz run forward and back: |H|² = 1/(1 + (f/100)^8) ≤ 1.5e-5 at
    # 400 Hz (analog bound; the bilinear digital filter attenuates more near Nyquist), ≈ 1 at 5 Hz
    assert 1 / (1 + (400 / 100) ** 8) < 2e-5
    slow, fast = sine(0.8, 5.0), sine(0.1, 400.0)
    rigid = rigid_velocity(T, np.column_stack([slow + fast, slow]))
    inner = slice(100, -100)  # filtfilt's edge transients stay out of the comparison
    np.testing.assert_allclose(rigid[inner, 0], slow[inner], atol=0.1 * 2e-5)
    np.testing.assert_allclose(rigid[inner, 1], slow[inner], atol=1e-8)


def test_rigid_velocity_error_of_a_mode_free_estimate():
    # a smooth bump at rest at both ends (no edge transients) plus a 400 Hz mode faded in and out
    bump = 0.8 * np.sin(np.pi * T / T[-1]) ** 2
    window = np.sin(np.pi * T / T[-1]) ** 4
    fast = 0.1 * window * np.sin(2 * np.pi * 400 * T)
    log = base_log(dtheta_rotor=np.column_stack([bump + fast, bump]))
    for name in ("raw", "filtered", "observed", "synthetic"):
        log[f"velocity_{name}"] = np.column_stack([bump, bump])
    m = compute_metrics(log, move_end_s=1.0, wafer_friction=0.3)
    # against the rotor velocity the error is the mode itself: RMS of 0.1 w(t) sin(ωt), i.e.
    # 0.1·sqrt(mean(w²)/2) = 0.1·sqrt((35/128)/2) for w = sin⁴ over a whole period of sin²
    expected = 0.1 * np.sqrt(35 / 128 / 2)
    np.testing.assert_allclose(m["velocity_error_rms"]["observed"], [expected, 0.0], rtol=2e-3, atol=1e-12)
    # against the rigid part the mode-free estimate is right: the error is ≪ the mode's RMS
    assert m["velocity_error_rms_rigid"]["observed"][0] < 1e-3 * expected
    assert m["velocity_error_rms_rigid"]["observed"][1] < 1e-6


def test_settling_time_of_an_exponential_decay():
    move_end, d0, tau = 0.5, 2e-3, 0.08  # decay starts at the end of the move
    distance = np.where(T < move_end, d0, d0 * np.exp(-(T - move_end) / tau))
    m = compute_metrics(base_log(wafer_distance=distance), move_end_s=move_end, wafer_friction=0.3)
    # d0 e^{-(t - t0)/τ} = band  ⇔  t = t0 + τ ln(d0/band); the metric reports the first sample
    # inside the band for good, so it is that instant rounded up to the 1 ms grid
    exact = tau * np.log(d0 / SETTLE_BAND_M)
    assert exact <= m["settling_time_s"] < exact + DT + 1e-12
    assert m["settling_time_s"] == pytest.approx(np.ceil(round(exact / DT, 9)) * DT, abs=1e-12)
    exact_ms = move_end + tau * np.log(d0 / MOVE_AND_SETTLE_BAND_M)  # from t = 0 (inside the move)
    assert exact_ms <= m["move_and_settle_time_s"] < exact_ms + DT + 1e-12
    # the throughput band (metrics.settle_band_m, default 10 µm), and another one given
    exact_band = move_end + tau * np.log(d0 / 10e-6)
    assert m["settle_band_m"] == 10e-6
    assert exact_band <= m["band_move_and_settle_time_s"] < exact_band + DT + 1e-12
    wide = compute_metrics(base_log(wafer_distance=distance), move_end_s=move_end, wafer_friction=0.3,
                           settle_band_m=1e-4)  # fmt: skip
    exact_wide = move_end + tau * np.log(d0 / 1e-4)
    assert exact_wide <= wide["band_move_and_settle_time_s"] < exact_wide + DT + 1e-12
    # residual vibration (issue 30): the largest distance after the move ends, whatever the band:
    # the first sample after t = 0.5 s, d0 e^{-DT/τ}
    assert m["residual_vibration_m"] == pytest.approx(d0 * np.exp(-DT / tau), rel=1e-9)


def test_residual_vibration_is_the_amplitude_after_the_move_whatever_the_band():
    # (issue 30 changed the definition: it was the peak-to-peak once inside 0.1 mm, bounded by that
    # band by construction; now the amplitude of the distance after the move ends)
    t_a = 0.8
    wobble = 60e-6 + 20e-6 * np.sin(2 * np.pi * 50 * (T - t_a))  # 40–80 µm: inside 0.1 mm
    distance = np.where(T < t_a, 5e-3, wobble)
    m = compute_metrics(base_log(wafer_distance=distance), move_end_s=0.5, wafer_friction=0.3)
    assert m["settling_time_s"] == pytest.approx(t_a - 0.5, abs=1e-12)
    assert m["residual_vibration_m"] == pytest.approx(5e-3, rel=1e-12)  # outside every band
    settled = compute_metrics(base_log(wafer_distance=np.where(T < 0.5, 5e-3, wobble)), move_end_s=0.5,
                              wafer_friction=0.3)  # fmt: skip
    assert settled["residual_vibration_m"] == pytest.approx(80e-6, rel=1e-9)  # the crest, not 40 µm
    # the 50 µm band is left again and again up to the end (last sample is 60 µm): never settles
    assert distance[-1] > MOVE_AND_SETTLE_BAND_M
    assert m["move_and_settle_time_s"] is None
    assert m["band_move_and_settle_time_s"] is None


def test_settled_before_the_move_ends_counts_zero_and_never_settling_is_none():
    m = compute_metrics(base_log(wafer_distance=np.full(N, 1e-5)), move_end_s=0.7, wafer_friction=0.3)
    assert m["settling_time_s"] == pytest.approx(0.0, abs=1e-12)  # t[700] - 0.7 up to round-off
    assert m["move_and_settle_time_s"] == 0.0
    assert m["residual_vibration_m"] == pytest.approx(1e-5, rel=1e-12)  # the distance it keeps
    late = np.where(T < 1.9, 1e-5, 2e-4)  # leaves the band at the end
    m = compute_metrics(base_log(wafer_distance=late), move_end_s=0.7, wafer_friction=0.3)
    assert m["settling_time_s"] is None and m["residual_vibration_m"] == pytest.approx(2e-4, rel=1e-12)
    assert m["move_and_settle_time_s"] is None
    ends = compute_metrics(base_log(wafer_distance=late), move_end_s=T[-1], wafer_friction=0.3)
    assert ends["residual_vibration_m"] is None  # no sample after the move


@pytest.mark.parametrize(("peak", "mu", "slip"), [(2.5, 0.3, False), (3.0, 0.3, True), (3.0, 0.31, False)])
def test_wafer_slip_against_mu_g(peak, mu, slip):
    acc = 1.0 + sine(peak - 1.0, 5.0)
    m = compute_metrics(base_log(wafer_acc=acc), move_end_s=1.0, wafer_friction=mu)
    assert m["peak_wafer_acceleration"] == pytest.approx(peak, rel=1e-12)
    assert m["wafer_acceleration_limit"] == pytest.approx(mu * G, rel=1e-15)  # 0.3 g = 2.942 m/s²
    assert m["wafer_slip"] is slip
    # the slip-margin requirement: peak ≤ (1 − margin) μ g, margin metrics.slip_margin (2 %)
    assert m["wafer_acceleration_allowed"] == pytest.approx(0.98 * mu * G, rel=1e-15)
    assert m["slip_margin_ok"] is (peak <= 0.98 * mu * G)
    strict = compute_metrics(base_log(wafer_acc=acc), move_end_s=1.0, wafer_friction=mu, slip_margin=0.2)
    assert strict["slip_margin_ok"] is (peak <= 0.8 * mu * G)


def test_slip_margin_at_the_edge():
    limit = 0.3 * G * 0.98
    for peak, ok in ((limit * (1 - 1e-9), True), (limit * (1 + 1e-9), False)):
        acc = np.where(np.arange(N) == 400, peak, 1.0)
        m = compute_metrics(base_log(wafer_acc=acc), move_end_s=1.0, wafer_friction=0.3)
        assert m["slip_margin_ok"] is ok and m["wafer_slip"] is False


def test_saturation_fraction():
    sat = np.zeros((N, 2), dtype=bool)
    sat[100:150, 0] = True  # 50 of 2000 ticks
    m = compute_metrics(base_log(saturated=sat), move_end_s=1.0, wafer_friction=0.3)
    assert m["saturated"] is True
    np.testing.assert_allclose(m["saturated_fraction"], [0.025, 0.0], rtol=1e-15)
    m = compute_metrics(base_log(), move_end_s=1.0, wafer_friction=0.3)
    assert m["saturated"] is False and m["saturated_fraction"] == [0.0, 0.0]


def test_simulate_reads_the_settle_band_and_the_slip_margin_of_the_scenario() -> None:
    """``metrics.settle_band_m`` and ``metrics.slip_margin`` reach the metrics of a run: a wider band
    is entered no later, and the margin asked is the one set (the effect shown on the same run)."""
    from ddrobot import scenario as sc
    from ddrobot.simulation import simulate

    short = {"trajectory.duration_s": 0.4, "trajectory.settle_s": 0.3}
    tight = simulate(sc.resolve(None, short), keep_timeseries=False).metrics
    wide = simulate(sc.resolve(None, {**short, "metrics.settle_band_m": 1e-3, "metrics.slip_margin": 0.1}),
                    keep_timeseries=False).metrics  # fmt: skip
    assert (tight["settle_band_m"], wide["settle_band_m"]) == (1e-5, 1e-3)
    assert (tight["slip_margin_required"], wide["slip_margin_required"]) == (0.02, 0.1)
    assert wide["band_move_and_settle_time_s"] < tight["band_move_and_settle_time_s"]
