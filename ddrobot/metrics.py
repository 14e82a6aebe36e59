"""Figures of merit of one run (DESIGN.md §6b; the issue's list of metrics).

Per-motor metrics are lists [m1, m2]; an undefined metric (a wafer that never settles) is None.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import signal

G = 9.80665  # m/s²
SETTLE_BAND_M = 1e-4  # settling: the wafer stays within 0.1 mm of its target
MOVE_AND_SETTLE_BAND_M = 50e-6  # move-and-settle: within ±50 µm
ESTIMATES = ("raw", "filtered", "observed", "synthetic", "notch")
# The rigid-body ("dominant dynamics", paper eq. 7) part of the rotor velocity: zero-phase 4th-order
# Butterworth at 100 Hz, above the 8 Hz loop and 40 Hz observer, below the motor-side resonances
# (≥ 300 Hz) that encoder noise excites and that no velocity feedback should follow.
RIGID_BAND_HZ = 100.0


def _rms(x: np.ndarray) -> list[float]:
    return np.sqrt(np.mean(x**2, axis=0)).tolist()


def _peak(x: np.ndarray) -> list[float]:
    return np.max(np.abs(x), axis=0).tolist()


def entry_time(t: np.ndarray, distance: np.ndarray, band: float, after: float) -> float | None:
    """First time ≥ ``after`` (s) from which ``distance`` stays within ``band`` to the end; None if never."""
    mask = t >= after
    if not np.any(mask):
        return None
    tt, dd = t[mask], distance[mask]
    outside = np.nonzero(dd > band)[0]
    if len(outside) == 0:
        return float(tt[0])
    if outside[-1] == len(dd) - 1:
        return None
    return float(tt[outside[-1] + 1])


def rigid_velocity(t: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Rigid-body part of a velocity log (N, n): zero-phase low-pass at :data:`RIGID_BAND_HZ`."""
    fs = 1.0 / float(t[1] - t[0]) if len(t) > 1 else 0.0
    if len(t) < 16 or RIGID_BAND_HZ >= 0.5 * fs:
        return velocity
    b, a = signal.butter(4, RIGID_BAND_HZ, "low", fs=fs)
    return signal.filtfilt(b, a, velocity, axis=0, padlen=min(3 * max(len(a), len(b)), len(t) - 1))


def compute_metrics(log: dict[str, np.ndarray], move_end_s: float, wafer_friction: float) -> dict[str, Any]:
    """Metrics from a run's log (arrays over ticks; per-motor arrays of shape (N, 2)).

    Parameters
    ----------
    log : dict
        ``t``, ``theta_ref``, ``theta_rotor``, ``dtheta_rotor``, ``velocity_<estimate>``, ``tau``,
        ``saturated``, ``twist``, ``wafer_distance`` (m, to the target), ``wafer_error`` (m, to the
        reference) and ``wafer_acc`` (m/s²), as the simulation loop logs them.
    move_end_s : float
        End of the commanded move, s.
    wafer_friction : float
        Friction coefficient μ between wafer and end effector.
    """
    t = log["t"]
    err = log["theta_ref"] - log["theta_rotor"]
    distance = log["wafer_distance"]
    settle = entry_time(t, distance, SETTLE_BAND_M, move_end_s)
    move_settle = entry_time(t, distance, MOVE_AND_SETTLE_BAND_M, float(t[0]))
    residual = None
    if settle is not None:
        after = distance[t >= settle]
        residual = float(np.max(after) - np.min(after))
    peak_acc = float(np.max(log["wafer_acc"]))
    limit = wafer_friction * G
    rigid = rigid_velocity(t, log["dtheta_rotor"])
    estimates = [n for n in ESTIMATES if np.all(np.isfinite(log[f"velocity_{n}"]))]
    velocity_error = {n: _rms(log[f"velocity_{n}"] - log["dtheta_rotor"]) for n in estimates}
    velocity_error_rigid = {n: _rms(log[f"velocity_{n}"] - rigid) for n in estimates}
    return {
        "tracking_error_rms": _rms(err),
        "tracking_error_peak": _peak(err),
        "wafer_error_peak_m": float(np.max(log["wafer_error"])),
        "wafer_error_rms_m": float(np.sqrt(np.mean(log["wafer_error"] ** 2))),
        "settling_time_s": None if settle is None else settle - move_end_s,
        "residual_vibration_m": residual,
        "move_and_settle_time_s": move_settle,
        "peak_twist_rad": _peak(log["twist"]),
        "velocity_error_rms": velocity_error,
        "velocity_error_rms_rigid": velocity_error_rigid,
        "peak_torque": _peak(log["tau"]),
        "rms_torque": _rms(log["tau"]),
        "peak_wafer_acceleration": peak_acc,
        "wafer_acceleration_limit": limit,
        "wafer_slip": bool(peak_acc > limit),
        "saturated": bool(np.any(log["saturated"])),
        "saturated_fraction": np.mean(log["saturated"], axis=0).tolist(),
    }
