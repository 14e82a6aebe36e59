"""Figures of merit of one run (docs/results.md; the issue's list of metrics).

Per-motor metrics are lists [m1, m2]; an undefined metric (a wafer that never settles) is None.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import signal

from controllers.velocity import ESTIMATES as VELOCITY_ESTIMATES

__all__ = [
    "DELAY_SEARCH_S",
    "ESTIMATES",
    "G",
    "MOVE_AND_SETTLE_BAND_M",
    "RIGID_BAND_HZ",
    "SETTLE_BAND_M",
    "SLIP_MARGIN",
    "THROUGHPUT_BAND_M",
    "band_figures",
    "compute_metrics",
    "disturbance_response",
    "entry_time",
    "rigid_velocity",
    "velocity_delay",
]

G = 9.80665  # m/s²
SETTLE_BAND_M = 1e-4  # settling: the wafer stays within 0.1 mm of its target
MOVE_AND_SETTLE_BAND_M = 50e-6  # move-and-settle: within ±50 µm
# metrics.settle_band_m's default: the band of band_move_and_settle_time_s (throughput, issue 30)
THROUGHPUT_BAND_M = 10e-6
SLIP_MARGIN = 0.02  # metrics.slip_margin's default: the wafer may use (1 - 0.02) μ g
ESTIMATES = VELOCITY_ESTIMATES  # the velocity estimates' names (controllers.velocity)
# The rigid-body ("dominant dynamics", paper eq. 7) part of the rotor velocity: zero-phase 4th-order
# Butterworth at 100 Hz, above the 8 Hz loop and 40 Hz observer, below the motor-side resonances
# (≥ 300 Hz) that encoder noise excites and that no velocity feedback should follow.
RIGID_BAND_HZ = 100.0
# velocity_delay_ms searches time shifts within ± this window (s): wider than the 20 Hz corrector
# filter's group delay (2 ζc / ωc ≈ 11 ms) with room on both sides.
DELAY_SEARCH_S = 0.04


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


def velocity_delay(t: np.ndarray, estimate: np.ndarray, true: np.ndarray, end_s: float) -> list[float | None]:
    """Equivalent time shift (s) of each column of ``estimate`` against ``true`` over t ≤ ``end_s``.

    The shift s minimizes Σ (estimate(t) − true(t + s))² (a least-squares fit of a pure time
    shift; for equal energies the lag maximizing their cross-correlation), searched over whole
    samples within ± :data:`DELAY_SEARCH_S` and refined between samples by a parabola through the
    three smallest sums. Negative: the estimate lags (it is a delayed copy); positive: it leads.
    None where the window is too short or the best shift is at the end of the search range.
    """
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    k = int(round(DELAY_SEARCH_S / dt)) if dt > 0 else 0
    a, b = k, min(int(np.searchsorted(t, end_s, side="right")), len(t) - k)
    out: list[float | None] = []
    for i in range(estimate.shape[1]):
        if k < 1 or b - a < 4 * k:
            out.append(None)
            continue
        est, ref = estimate[a:b, i], true[a - k : b + k, i]
        cross = np.correlate(ref, est, mode="valid")  # Σ est·ref shifted by −k … +k samples
        energy = np.cumsum(np.concatenate(([0.0], ref**2)))
        window = energy[b - a :] - energy[: -(b - a)]  # Σ ref² over each shifted window
        cost = window - 2 * cross  # + Σ est², the same for every shift
        j = int(np.argmin(cost))
        if j in (0, len(cost) - 1):
            out.append(None)
            continue
        c0, c1, c2 = cost[j - 1], cost[j], cost[j + 1]
        curve = c0 - 2 * c1 + c2
        frac = 0.5 * (c0 - c2) / curve if curve > 0 else 0.0
        out.append(float((j - k + frac) * dt))
    return out


def disturbance_response(
    t: np.ndarray, position: np.ndarray, undisturbed: np.ndarray, start_s: float, band: float = SETTLE_BAND_M
) -> dict[str, Any]:
    """How far a disturbance pushes the wafer off the path it follows without it, and for how long.

    ``position`` and ``undisturbed`` are the wafer positions (N, 2) (m) of the same run with and
    without the disturbance (same noise, same reference); from ``start_s`` on, the deviation is
    their distance. ``recovery_time_s``: from ``start_s`` until the deviation stays within
    ``band`` (m) to the end of the run (0 if it never leaves it; None if it is outside at the end).
    """
    n = min(len(position), len(undisturbed), len(t))
    dev = np.linalg.norm(np.asarray(position)[:n] - np.asarray(undisturbed)[:n], axis=1)
    tt = np.asarray(t)[:n]
    mask = tt >= start_s
    if not np.any(mask):
        return {"peak_deviation_m": None, "rms_deviation_m": None, "peak_time_s": None,
                "recovery_time_s": None, "band_m": band}  # fmt: skip
    after = dev[mask]
    back = entry_time(tt, dev, band, start_s)
    return {
        "peak_deviation_m": float(np.max(after)),
        "rms_deviation_m": float(np.sqrt(np.mean(after**2))),
        "peak_time_s": float(tt[mask][int(np.argmax(after))]),
        "recovery_time_s": None if back is None else back - float(tt[mask][0]),
        "band_m": band,
    }


def _reference_acceleration(log: dict[str, np.ndarray]) -> float | None:
    """Peak acceleration (m/s²) of the wafer reference: second differences of its positions."""
    if "wafer_ref_x" not in log or len(log["t"]) < 3:
        return None
    dt = float(log["t"][1] - log["t"][0])
    xy = np.column_stack([log["wafer_ref_x"], log["wafer_ref_y"]])
    acc = (xy[2:] - 2 * xy[1:-1] + xy[:-2]) / dt**2
    return float(np.max(np.linalg.norm(acc, axis=1)))


def position_figures(
    t: np.ndarray,
    error: np.ndarray,
    distance: np.ndarray,
    move_end_s: float,
    names: dict[str, str],
    settle_band_m: float = THROUGHPUT_BAND_M,
) -> dict[str, Any]:
    """Figures of a point's path (m): its error to the reference and its distance to the target,
    under the metric names ``names`` gives for error_peak, error_rms, settling, residual,
    move_and_settle, band_move_and_settle, post_rms and post_peak.

    ``residual`` is the amplitude of the residual vibration: the largest distance to the target
    after the move ends (t > ``move_end_s``), whatever the band; None if the run ends with the move.
    ``band_move_and_settle`` is the time from the start until the distance stays within
    ``settle_band_m`` (m) to the end of the run; None if it never does.
    """
    settle = entry_time(t, distance, SETTLE_BAND_M, move_end_s)
    after_end = distance[t > move_end_s]
    after_move = distance[t >= move_end_s]
    values = {
        "error_peak": float(np.max(error)),
        "error_rms": float(np.sqrt(np.mean(error**2))),
        "settling": None if settle is None else settle - move_end_s,
        "residual": float(np.max(after_end)) if len(after_end) else None,
        "move_and_settle": entry_time(t, distance, MOVE_AND_SETTLE_BAND_M, float(t[0])),
        "band_move_and_settle": entry_time(t, distance, settle_band_m, float(t[0])),
        "post_rms": float(np.sqrt(np.mean(after_move**2))) if len(after_move) else None,
        "post_peak": float(np.max(after_move)) if len(after_move) else None,
    }
    return {names[k]: v for k, v in values.items()}


def band_figures(
    t: np.ndarray,
    distance: np.ndarray,
    acceleration: np.ndarray | None,
    wafer_friction: float,
    settle_band_m: float = THROUGHPUT_BAND_M,
    slip_margin: float = SLIP_MARGIN,
    prefix: str = "",
) -> dict[str, Any]:
    """The throughput figures of one point (issue 30): move-and-settle into a band and the slip margin.

    Parameters
    ----------
    t : (N,) array
        Times, s (the move starts at ``t[0]``).
    distance : (N,) array
        Distance of the wafer (or tool) to its target, m.
    acceleration : (N,) array or None
        Magnitude of the wafer's actual acceleration, m/s² (None: no wafer, no slip figures).
    wafer_friction : float
        μ between wafer and end effector.
    settle_band_m : float
        The band, m (> 0).
    slip_margin : float
        The required margin below μ g, a fraction in [0, 1).
    prefix : str
        Put before the names (``"tool_"`` for the tool frame).

    Returns
    -------
    dict
        ``settle_band_m`` (m), ``<prefix>band_move_and_settle_time_s`` (s; None if never) and, with
        an acceleration, ``slip_margin_required`` (1), ``wafer_acceleration_allowed`` ((1 − margin) μ g,
        m/s²) and ``slip_margin_ok`` (the peak acceleration is at most that).
    """
    out: dict[str, Any] = {
        "settle_band_m": float(settle_band_m),
        f"{prefix}band_move_and_settle_time_s": entry_time(t, distance, settle_band_m, float(t[0])),
    }
    if acceleration is not None:
        allowed = (1.0 - slip_margin) * wafer_friction * G
        out |= {
            "slip_margin_required": float(slip_margin),
            "wafer_acceleration_allowed": allowed,
            "slip_margin_ok": bool(float(np.max(acceleration)) <= allowed),
        }
    return out


WAFER_NAMES = {
    "error_peak": "wafer_error_peak_m", "error_rms": "wafer_error_rms_m", "settling": "settling_time_s",
    "residual": "residual_vibration_m", "move_and_settle": "move_and_settle_time_s",
    "band_move_and_settle": "band_move_and_settle_time_s",
    "post_rms": "post_move_wafer_distance_rms_m", "post_peak": "post_move_wafer_distance_peak_m",
}  # fmt: skip
TOOL_NAMES = {
    "error_peak": "tool_error_peak_m", "error_rms": "tool_error_rms_m", "settling": "tool_settling_time_s",
    "residual": "tool_residual_vibration_m", "move_and_settle": "tool_move_and_settle_time_s",
    "band_move_and_settle": "tool_band_move_and_settle_time_s",
    "post_rms": "post_move_tool_distance_rms_m", "post_peak": "post_move_tool_distance_peak_m",
}  # fmt: skip


def compute_metrics(
    log: dict[str, np.ndarray],
    move_end_s: float,
    wafer_friction: float,
    settle_band_m: float = THROUGHPUT_BAND_M,
    slip_margin: float = SLIP_MARGIN,
) -> dict[str, Any]:
    """Metrics from a run's log (arrays over ticks; per-motor arrays of shape (N, n)).

    Parameters
    ----------
    log : dict
        ``t``, ``theta_ref`` (the move's link reference), ``theta_ref_rotor`` (optional: the rotor
        reference the encoder loop tracked, with compliance feedforward), ``theta_rotor``,
        ``dtheta_rotor``, ``velocity_<estimate>``, ``tau``, ``saturated``, ``twist``,
        ``tool_error`` and ``tool_distance`` (m: the tool frame to its reference and to its
        target), as the simulation loop logs them; on the wafer arm also ``wafer_distance``,
        ``wafer_error`` (m) and ``wafer_acc`` (m/s²), with ``wafer_ref_x``/``wafer_ref_y`` the
        reference's acceleration; with ``theta_link`` the link-side metrics.
    move_end_s : float
        End of the commanded move, s.
    wafer_friction : float
        Friction coefficient μ between wafer and end effector.
    settle_band_m : float
        The band of ``band_move_and_settle_time_s`` (``metrics.settle_band_m``), m.
    slip_margin : float
        The margin below μ g that ``slip_margin_ok`` requires (``metrics.slip_margin``), a fraction.
    """
    t = log["t"]
    err = log.get("theta_ref_rotor", log["theta_ref"]) - log["theta_rotor"]  # what the encoder loop tracks
    rigid = rigid_velocity(t, log["dtheta_rotor"])
    estimates = [n for n in ESTIMATES if np.all(np.isfinite(log[f"velocity_{n}"]))]
    velocity_error = {n: _rms(log[f"velocity_{n}"] - log["dtheta_rotor"]) for n in estimates}
    velocity_error_rigid = {n: _rms(log[f"velocity_{n}"] - rigid) for n in estimates}
    delay = {}
    for n in estimates:
        shifts = velocity_delay(t, log[f"velocity_{n}"], log["dtheta_rotor"], move_end_s)
        delay[n] = [None if d is None else 1e3 * d for d in shifts]
    wafer: dict[str, Any] = {}
    if "wafer_error" in log:
        peak_acc = float(np.max(log["wafer_acc"]))
        limit = wafer_friction * G
        wafer = {
            **position_figures(
                t, log["wafer_error"], log["wafer_distance"], move_end_s, WAFER_NAMES, settle_band_m
            ),
            "peak_wafer_acceleration": peak_acc,
            "wafer_acceleration_limit": limit,
            "wafer_slip": bool(peak_acc > limit),
            "slip_margin_mps2": limit - peak_acc,
            "slip_margin_ratio": (limit - peak_acc) / limit if limit > 0 else None,
            "reference_wafer_acceleration_peak": _reference_acceleration(log),
            **band_figures(
                t, log["wafer_distance"], log["wafer_acc"], wafer_friction, settle_band_m, slip_margin
            ),
        }
    tool = {}
    if "tool_error" in log:
        tool = position_figures(
            t, log["tool_error"], log["tool_distance"], move_end_s, TOOL_NAMES, settle_band_m
        )
        tool["settle_band_m"] = float(settle_band_m)
    extra: dict[str, Any] = {}
    if "theta_link" in log:
        link_err = log["theta_ref"] - log["theta_link"]
        extra["link_tracking_error_rms"] = _rms(link_err)
        extra["link_tracking_error_peak"] = _peak(link_err)
    return {
        "tracking_error_rms": _rms(err),
        "tracking_error_peak": _peak(err),
        **wafer,
        **tool,
        "peak_twist_rad": _peak(log["twist"]),
        "velocity_error_rms": velocity_error,
        "velocity_error_rms_rigid": velocity_error_rigid,
        "peak_torque": _peak(log["tau"]),
        "rms_torque": _rms(log["tau"]),
        "velocity_delay_ms": delay,
        **extra,
        "saturated": bool(np.any(log["saturated"])),
        "saturated_fraction": np.mean(log["saturated"], axis=0).tolist(),
    }
