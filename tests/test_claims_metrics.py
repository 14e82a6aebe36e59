"""The metrics the claims add (time shift of an estimate, slip margin, link side, disturbance
response), on hand-built signals whose answers are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from ddrobot.metrics import (
    DELAY_SEARCH_S,
    SETTLE_BAND_M,
    compute_metrics,
    disturbance_response,
    velocity_delay,
)

DT = 5e-4
T = np.arange(3000) * DT  # 1.5 s at 2 kHz
G = 9.80665


def bump(t: np.ndarray) -> np.ndarray:
    """A smooth velocity profile at rest outside 0.1–1.1 s (minimum-jerk-like)."""
    x = np.clip((t - 0.1) / 1.0, 0.0, 1.0)
    return 30 * x**2 * (1 - x) ** 2


@pytest.mark.parametrize("shift_s", [-11.4e-3, -0.25e-3, 0.0, 1.6e-3, 7.77e-3])
def test_velocity_delay_recovers_a_pure_time_shift(shift_s: float) -> None:
    true = np.column_stack([bump(T), 0.5 * bump(T)])
    estimate = np.column_stack([bump(T + shift_s), 0.5 * bump(T + shift_s)])  # estimate(t) = true(t + s)
    got = velocity_delay(T, estimate, true, end_s=1.1)
    np.testing.assert_allclose(got, [shift_s, shift_s], atol=0.02 * DT)


def test_velocity_delay_of_noise_and_out_of_range_shifts() -> None:
    rng = np.random.default_rng(0)
    true = bump(T)[:, None]
    noisy = true + 0.05 * rng.standard_normal(true.shape)  # unbiased noise: no shift
    assert abs(velocity_delay(T, noisy, true, 1.1)[0]) < DT
    late = bump(T - 2 * DELAY_SEARCH_S)[:, None]  # beyond the search range: no answer
    assert velocity_delay(T, late, true, 1.1) == [None]
    assert velocity_delay(T[:50], true[:50], true[:50], 1.1) == [None]  # window too short


def _log(**changes: np.ndarray) -> dict[str, np.ndarray]:
    n = len(T)
    ramp = np.column_stack([0.1 * T, -0.2 * T])
    vel = np.column_stack([bump(T), bump(T)])
    log = {
        "t": T.copy(),
        "theta_ref": ramp + np.column_stack([2e-3 * np.sin(2 * np.pi * 4 * T), np.zeros(n)]),
        "theta_rotor": ramp.copy(),
        "theta_link": ramp - np.column_stack([np.zeros(n), np.full(n, 3e-4)]),
        "dtheta_rotor": vel,
        "tau": np.zeros((n, 2)),
        "saturated": np.zeros((n, 2), dtype=bool),
        "twist": np.zeros((n, 2)),
        "wafer_distance": np.where(T < 1.0, 1e-2, 2e-5 + 1e-5 * np.sin(2 * np.pi * 50 * T)),
        "wafer_error": np.full(n, 1e-5),
        "wafer_acc": np.full(n, 3.0),
        # reference x = 0.2 + 0.7 t²: a constant 1.4 m/s² (second differences are exact)
        "wafer_ref_x": 0.2 + 0.7 * T**2,
        "wafer_ref_y": np.zeros(n),
    }
    for name in ("raw", "filtered", "observed", "synthetic"):
        log[f"velocity_{name}"] = vel.copy()
    log["velocity_filtered"] = np.column_stack([bump(T - 0.011), bump(T - 0.011)])
    log["velocity_notch"] = np.full((n, 2), np.nan)
    log.update(changes)
    return log


def test_link_side_slip_margin_reference_and_post_move_metrics() -> None:
    m = compute_metrics(_log(), move_end_s=1.0, wafer_friction=0.3)
    # link error: motor 1 is the rotor's sine (2 mrad amplitude), motor 2 a constant 0.3 mrad
    np.testing.assert_allclose(m["link_tracking_error_peak"], [2e-3, 3e-4], rtol=1e-9)
    np.testing.assert_allclose(m["link_tracking_error_rms"], [2e-3 / np.sqrt(2), 3e-4], rtol=1e-9)
    limit = 0.3 * G
    assert m["slip_margin_mps2"] == pytest.approx(limit - 3.0, rel=1e-12)  # negative: it slips
    assert m["slip_margin_ratio"] == pytest.approx((limit - 3.0) / limit, rel=1e-12)
    assert m["reference_wafer_acceleration_peak"] == pytest.approx(1.4, rel=1e-6)
    assert m["post_move_wafer_distance_peak_m"] == pytest.approx(3e-5, rel=1e-6)  # 50 Hz crest hit
    assert m["velocity_delay_ms"]["filtered"] == pytest.approx([-11.0, -11.0], abs=0.02)
    assert m["velocity_delay_ms"]["synthetic"] == pytest.approx([0.0, 0.0], abs=1e-3)
    assert "notch" not in m["velocity_delay_ms"]  # NaN estimate: left out, as in velocity_error_rms
    bare = _log()
    del bare["theta_link"], bare["wafer_ref_x"], bare["wafer_ref_y"]
    m = compute_metrics(bare, move_end_s=1.0, wafer_friction=0.3)
    assert "link_tracking_error_rms" not in m and m["reference_wafer_acceleration_peak"] is None


def test_disturbance_response_of_a_decaying_step() -> None:
    start, d0, tau = 0.5, 1e-3, 0.05
    base = np.column_stack([0.2 + 0.5 * T, np.zeros_like(T)])
    push = np.where(T >= start, d0 * np.exp(-(T - start) / tau), 0.0)
    pushed = base + np.column_stack([0.6 * push, 0.8 * push])  # |offset| = push
    r = disturbance_response(T, pushed, base, start)
    assert r["peak_deviation_m"] == pytest.approx(d0, rel=1e-12) and r["peak_time_s"] == pytest.approx(start)
    exact = tau * np.log(d0 / SETTLE_BAND_M)  # first sample inside the band for good
    assert exact <= r["recovery_time_s"] < exact + DT + 1e-12
    r = disturbance_response(T, base + 1e-5, base, start)  # never leaves the band
    assert r["recovery_time_s"] == pytest.approx(0.0, abs=1e-12)
    r = disturbance_response(T, base + np.column_stack([push * 0 + 2e-4, 0 * push]), base, start)
    assert r["recovery_time_s"] is None  # outside the band at the end
    short = disturbance_response(T, pushed[:100], base, start)  # a run that stopped before the step
    assert short["peak_deviation_m"] is None
