"""``ddrobot identify``: the controller's model from a robot's own log (docs/identification.md).

Rigid body, rotors and friction by weighted least squares on the base-parameter regressor in motor
coordinates (:mod:`ddrobot.regressor`), from zero-phase filtered encoder angles and torques; a
physically consistent estimate (every body's pseudo-inertia positive definite: an LMI, solved with
cvxpy; Wensing, Kim and Slotine 2017); the flexible mode per motor from the multisine segments of
the excitation (:mod:`ddrobot.frf`). Accepted logs: a result folder, or a CSV / Parquet file with
``t`` (s), ``theta_encoder.m1..`` (rad, m) and ``tau_applied.m1..`` (N m, N; ``tau.m1..`` is
accepted when there is no ``tau_applied``); optional ``ddtheta_ref.m1..`` (the excitation's
acceleration, the FRF's instrument) and ``saturated.m1..``.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.signal

from ddrobot.errors import InputError
from ddrobot.ranges import Range
from ddrobot.regressor import BaseParameters, MotorRegressor, base_parameters

__all__ = [
    "OPTION_RANGES",
    "Identification",
    "check_log",
    "check_options",
    "identify",
    "identify_to_folder",
    "read_identification_log",
]

TORQUE_COLUMNS = ("tau_applied", "tau")
SEE_TOL = 1e-6  # a base direction whose normalized singular value is below this is not seen
MIN_ROWS = 50  # a log shorter than this is refused
SAMPLING_JITTER = 0.1  # a sample period more than this fraction off the median is a gap (or jitter)
# The allowed range of each numeric option of identify (``ddrobot identify``'s flags, `_` as `-`);
# cutoff_hz is also held below 0.45 × the log's rate and above the excitation's top harmonic.
OPTION_RANGES: dict[str, Range] = {
    "cutoff_hz": Range("Hz", low=0.0, low_open=True),
    "min_speed": Range("rad/s (m/s on a prismatic axis)", low=0.0, note="0 = every sample"),
    "coulomb_smoothing": Range("rad/s (m/s)", low=0.0, note="0 = sign(θ̇)"),
    "regularization": Range("", low=0.0),
    "mode_min_hz": Range("Hz", low=0.0, low_open=True),
}


def check_options(options: dict[str, Any]) -> None:
    """InputError naming the flag (``--cutoff-hz``) of the first option of :func:`identify` outside
    :data:`OPTION_RANGES` (None is the default of ``coulomb_smoothing`` and ``torque_held``)."""
    from ddrobot.ranges import check_number

    for name, rng in OPTION_RANGES.items():
        if options.get(name) is not None:
            check_number(f"--{name.replace('_', '-')}", options[name], rng)
    for name in ("ripple", "twist_correction", "torque_held"):
        value = options.get(name)
        if value is not None and not isinstance(value, bool | np.bool_):
            raise InputError(f"{name}: {value!r} is not allowed; true or false")


def _numeric(frame: pd.DataFrame, column: str) -> np.ndarray:
    """A log column as finite floats; InputError naming the column and the first bad row."""
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.argmax(bad))
        raw = frame[column].iloc[k]
        raw = raw.item() if isinstance(raw, np.generic) else raw
        raise InputError(
            f"LOG: column {column!r} has {raw!r} in row {k} ({int(bad.sum())} such rows); "
            "every value must be a finite number"
        )
    return values


def check_log(frame: pd.DataFrame, n: int, torque: str) -> None:
    """InputError, one line naming the column, unless the log is usable for a robot of ``n``
    motors: ``t`` finite, increasing and evenly sampled, at least :data:`MIN_ROWS` rows; the
    ``n`` encoder and torque columns (and ``ddtheta_ref``/``saturated`` where given) present for
    every motor and finite; every motor moved and every torque nonzero (the motion excited)."""
    if "t" not in frame:
        raise InputError("LOG: no column 't' (s)")
    if len(frame) < MIN_ROWS:
        raise InputError(f"LOG: {len(frame)} rows is not allowed; at least {MIN_ROWS} are needed")
    t = _numeric(frame, "t")
    dt = np.diff(t)
    if not np.all(dt > 0):
        k = int(np.argmax(~(dt > 0)))
        raise InputError(
            f"LOG: column 't' goes from {float(t[k])!r} to {float(t[k + 1])!r} s at row {k + 1}; time "
            "must increase from row to row"
        )
    period = float(np.median(dt))
    off = np.abs(dt / period - 1)
    if off.max() > SAMPLING_JITTER:
        k = int(np.argmax(off))
        raise InputError(
            f"LOG: column 't' steps {dt[k]:.6g} s at row {k + 1}, the log's period is {period:.6g} s; the "
            f"samples must be evenly spaced (within {SAMPLING_JITTER:.0%}): a gap or a jittery clock"
        )
    encoders = sorted(c for c in frame.columns if str(c).startswith("theta_encoder.m"))
    if len(encoders) != n:
        raise InputError(
            f"LOG: {len(encoders)} encoder columns (theta_encoder.m*) is not allowed; the scenario's robot "
            f"has {n} motors: theta_encoder.m1 .. theta_encoder.m{n}"
        )
    optional = [p for p in ("ddtheta_ref", "saturated") if any(f"{p}.m{i + 1}" in frame for i in range(n))]
    for prefix in ("theta_encoder", torque, *optional):
        for i in range(n):
            column = f"{prefix}.m{i + 1}"
            if column not in frame:
                raise InputError(
                    f"LOG: no column {column!r}; the robot has {n} motors and the log needs {prefix}.m1 .. "
                    f"{prefix}.m{n}"
                )
            values = _numeric(frame, column)
            if prefix == "theta_encoder" and np.ptp(values) == 0:
                raise InputError(
                    f"LOG: column {column!r} is {values[0]:g} throughout; motor {i + 1} never moves, and the "
                    "identification needs every motor excited (ddrobot excite's move)"
                )
            if prefix == torque and not np.any(values):
                raise InputError(
                    f"LOG: column {column!r} is 0 throughout; the identification needs the torques applied"
                )


def read_identification_log(
    path: str | Path, scenario_file: str | None = None, overrides: tuple[str, ...] = ()
) -> tuple[pd.DataFrame, dict[str, Any], str]:
    """The log, its scenario (a result folder's own, else ``scenario_file``, else the paper's) and
    the torque column's name."""
    from ddrobot import scenario as sc

    p = Path(path)
    if p.is_dir():
        from ddrobot.results import is_result, read_scenario, read_timeseries

        if not is_result(p):
            raise InputError(f"LOG: {str(p)!r} is a folder but not a result folder (no metrics.json)")
        frame = read_timeseries(p)
        scenario = (
            sc.load(scenario_file, list(overrides))
            if scenario_file
            else sc.resolve(read_scenario(p), list(overrides))
        )
    elif p.is_file():
        try:
            frame = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
        except Exception as exc:  # noqa: BLE001 - any reader error is a bad file
            raise InputError(f"LOG: {str(p)!r} is not a readable CSV or Parquet file ({exc})") from None
        scenario = sc.load(scenario_file, list(overrides))
    else:
        raise InputError(f"LOG: {str(p)!r} does not exist")
    if "t" not in frame:
        raise InputError("LOG: no column 't' (s)")
    n = sum(1 for c in frame.columns if c.startswith("theta_encoder.m"))
    if n == 0:
        raise InputError("LOG: no encoder columns theta_encoder.m1.. (rad, m)")
    torque = next((name for name in TORQUE_COLUMNS if f"{name}.m1" in frame), None)
    if torque is None:
        raise InputError(
            f"LOG: no torque columns ({' or '.join(f'{c}.m1..' for c in TORQUE_COLUMNS)}, N m); "
            "the identification needs the applied torques"
        )
    return frame, scenario, torque


def _lowpass(x: np.ndarray, cutoff_hz: float, fs: float) -> np.ndarray:
    b, a = scipy.signal.butter(4, cutoff_hz / (0.5 * fs))
    return scipy.signal.filtfilt(b, a, x, axis=0)


@dataclass(frozen=True)
class Identification:
    """What :func:`identify` found (SI units; parameters in :class:`MotorRegressor` order)."""

    regressor: MotorRegressor
    base: BaseParameters
    base_ls: np.ndarray  # weighted least squares
    base_std: np.ndarray  # its standard errors
    base_consistent: np.ndarray  # of the physically consistent estimate
    full: np.ndarray  # the physically consistent full parameter vector
    ripple: np.ndarray  # N m: sin and cos amplitudes of the ripple per motor (empty: not fitted)
    condition: float  # of the column-normalized base regressor of the fit data
    residual_rms: np.ndarray  # N m per motor, fit data
    holdout_rms: np.ndarray  # N m per motor, held-out data, consistent model
    holdout: dict[str, np.ndarray]  # t, measured, predicted
    modes: dict[int, Any]
    frf: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]
    first_mode_hz: float | None
    locked_rotor_hz: list[float]
    dt: float = 0.0  # s, the log's sample period


def _windows(frame: pd.DataFrame, scenario: dict[str, Any]) -> tuple[Any, Any, Any]:
    """Fit and hold-out time windows (s), and the excitation move (None for a log of another move)."""
    t = frame["t"].to_numpy()
    traj = scenario["trajectory"]
    if traj.get("kind") == "fourier":
        from ddrobot.excitation import fourier_move

        move = fourier_move(traj)
        period = 1.0 / move.frequency_hz
        if move.periods < 3:
            raise InputError(
                f"trajectory.periods: {move.periods} is too few; identification needs ≥ 3 "
                "(one settles, one is held out)"
            )
        end = min(move.fourier_duration, t[-1])
        if end < 3 * period:
            raise InputError(
                f"LOG: {t[-1]:.3g} s is too short for the excitation's Fourier part "
                f"({move.fourier_duration:g} s, 3 periods needed)"
            )
        return (period, end - period), (end - period, end), move
    span = t[-1] - t[0]
    return (t[0] + 0.05 * span, t[0] + 0.75 * span), (t[0] + 0.75 * span, t[-1]), None


def identify(
    frame: pd.DataFrame,
    scenario: dict[str, Any],
    torque: str = "tau_applied",
    *,
    cutoff_hz: float = 8.0,
    min_speed: float = 0.1,
    regularization: float = 1e-8,
    mode_min_hz: float = 10.0,
    twist_correction: bool = True,
    coulomb_smoothing: float | None = None,
    ripple: bool = True,
    torque_held: bool | None = None,
) -> Identification:
    """Identify the rigid body, rotors, friction and the flexible modes from a log (module docstring).

    Parameters
    ----------
    cutoff_hz : float
        Hz, the zero-phase Butterworth low-pass on the encoder angles and torques (below the first
        mode, above the excitation's band).
    min_speed : float
        rad/s (m/s on a prismatic axis): samples of a motor slower than this are left out (Coulomb
        friction's sign); per motor at most a tenth of its peak speed in the fit window (a Z lift's
        0.5 m/s travel is not held to a rotary axis' 0.1 rad/s).
    regularization : float
        Weight of the pull towards the URDF's nominal parameters in the consistent estimate,
        relative to the data's; it settles the directions the torques do not see.
    twist_correction : bool
        With the modes identified, refit the link-side columns at θ_link = θ − K̂⁻¹ τ_spring.
    coulomb_smoothing : float, optional
        rad/s (m/s): Coulomb friction's shape tanh(θ̇ / this); 0 = sign(θ̇); default the scenario's
        ``plant.friction.smoothing`` (an ASSUMED drive property: set it for a real drive).
    ripple : bool
        Fit the torque ripple a sin(N θ) + b cos(N θ) per motor, N = the scenario's
        ``plant.ripple.cycles_per_rev`` (``cycles_per_m`` on a prismatic axis).
    mode_min_hz : float
        Hz: the lowest mode the FRF must resolve; a segment whose line spacing is coarser than a
        quarter of it is an input error.
    """
    from ddrobot.simulation import build_robot

    check_options({"cutoff_hz": cutoff_hz, "min_speed": min_speed, "regularization": regularization,
                   "mode_min_hz": mode_min_hz, "coulomb_smoothing": coulomb_smoothing, "ripple": ripple,
                   "twist_correction": twist_correction, "torque_held": torque_held})  # fmt: skip
    nominal = build_robot(scenario, controller=False, as_built=True)
    reg = MotorRegressor(nominal)
    n = reg.n
    check_log(frame, n, torque)
    t = frame["t"].to_numpy(dtype=float)
    fs = 1.0 / float(np.median(np.diff(t)))
    theta = frame[[f"theta_encoder.m{i + 1}" for i in range(n)]].to_numpy(dtype=float)
    tau = frame[[f"{torque}.m{i + 1}" for i in range(n)]].to_numpy(dtype=float)
    fit_w, hold_w, move = _windows(frame, scenario)
    limit = np.asarray(scenario["plant"]["torque_limit"], dtype=float)
    in_use = (t >= fit_w[0]) & (t <= hold_w[1])
    sat_cols = [f"saturated.m{i + 1}" for i in range(n)]
    saturated = (np.abs(tau[in_use]) >= 0.999 * limit).any(axis=1)
    if all(c in frame for c in sat_cols):
        saturated |= frame.loc[in_use, sat_cols].to_numpy(dtype=bool).any(axis=1)
    if saturated.any():
        k = int(np.argmax(saturated))
        raise InputError(
            f"LOG: the torque saturates at t = {t[in_use][k]:.4g} s (limit {limit.tolist()} N m): "
            "its rigid-body torques are not the applied ones; excite less hard"
        )
    if cutoff_hz >= 0.45 * fs:
        raise InputError(
            f"--cutoff-hz: {cutoff_hz:g} Hz is not allowed; below 0.45 × the log's rate {fs:g} Hz"
        )
    if move is not None and cutoff_hz <= 1.5 * move.frequency_hz * move.sine.shape[1]:
        top = move.frequency_hz * move.sine.shape[1]
        raise InputError(
            f"--cutoff-hz: {cutoff_hz:g} Hz is not allowed; above 1.5 × the excitation's top harmonic "
            f"{top:g} Hz (trajectory.frequency_hz × its {move.sine.shape[1]} harmonics), or the low-pass "
            "takes the motion out of the fit"
        )
    if torque_held is None:  # a current loop's lagged torque is the state at the tick, not held
        torque_held = not (torque == "tau_applied" and scenario["plant"]["current_loop_lag_s"] > 0)
    # a torque held from its tick to the next (zero-order hold) acts, smoothly, half a period later
    # than it is logged: at the ticks, where the encoder is read, the torque that acts is the mean
    # of this tick's and the last one's (unaligned, the fit sees T/2 M θ⃛ = −T/2 M ω² θ̇: a viscous
    # term too low by T/2 M ω², 20 % on UR5's shoulder)
    acting = np.vstack([tau[:1], 0.5 * (tau[1:] + tau[:-1])]) if torque_held else tau
    th_f, tau_f = _lowpass(theta, cutoff_hz, fs), _lowpass(acting, cutoff_hz, fs)
    dt = 1.0 / fs
    dth = np.gradient(th_f, dt, axis=0)
    ddth = np.gradient(dth, dt, axis=0)
    step = max(1, int(fs / (10 * cutoff_hz)))  # decimate to 10 × the cutoff

    def rows(window: tuple[float, float]) -> np.ndarray:
        return np.flatnonzero((t >= window[0]) & (t < window[1]))[::step]

    fit, hold = rows(fit_w), rows(hold_w)
    if len(fit) < 5 * reg.size // max(n, 1):
        raise InputError(f"LOG: {len(fit)} samples in the fit window are too few for {reg.size} parameters")
    # friction columns filtered as the torque is (parallel filtering: F(τ) = F(Y) p); the rigid
    # columns are smooth functions of the filtered angles already
    if coulomb_smoothing is None:
        coulomb_smoothing = float(scenario["plant"]["friction"]["smoothing"])
    shape = np.tanh(dth / coulomb_smoothing) if coulomb_smoothing > 0 else np.sign(dth)
    friction_cols = np.hstack([_lowpass(shape, cutoff_hz, fs), dth])
    # torque ripple (cogging) per motor: a sin(N θ) + b cos(N θ), N periods per revolution (metre)
    wave = _ripple_wavenumbers(scenario, nominal) if ripple else np.zeros(0)
    ripple_cols = (
        _lowpass(np.hstack([np.sin(wave * theta), np.cos(wave * theta)]), cutoff_hz, fs)
        if ripple
        else np.zeros((len(t), 0))
    )
    n_extra = ripple_cols.shape[1]

    def regressor(idx: np.ndarray, link: tuple[np.ndarray, ...] | None = None) -> np.ndarray:
        y = reg(th_f[idx], dth[idx], ddth[idx])
        if link is not None:  # the link side at θ_link; rotors and friction at the encoder
            y[:, :, : reg.n_body] = reg(link[0][idx], link[1][idx], link[2][idx])[:, :, : reg.n_body]
        i = np.arange(n)
        y[:, i, reg.n_body + n + i] = friction_cols[idx][:, :n]
        y[:, i, reg.n_body + 2 * n + i] = friction_cols[idx][:, n:]
        if not n_extra:
            return y
        extra = np.zeros((len(idx), n, n_extra))
        extra[:, i, i] = ripple_cols[idx][:, :n]
        extra[:, i, n + i] = ripple_cols[idx][:, n:]
        return np.concatenate([y, extra], axis=2)

    y = regressor(fit)  # (N, n, p)
    b = tau_f[fit]
    # Coulomb's sign is known away from zero speed; the threshold in each axis' own units
    peak = np.abs(dth[fit]).max(axis=0)
    min_speed = np.minimum(min_speed, 0.1 * peak)
    keep = np.abs(dth[fit]) >= min_speed
    base = base_parameters(reg)
    columns = np.concatenate([base.independent, reg.size + np.arange(n_extra)])
    yb = y[:, :, columns]
    # too little excitation: the directions of the base regressor the data do not see
    rows_all = yb[keep]
    scale = np.linalg.norm(rows_all, axis=0)
    zero = scale <= 1e-12 * max(float(scale.max()), 1e-300)
    blind = [base.names[i] for i in np.flatnonzero(zero[: len(base.names)])]
    seen = np.flatnonzero(~zero)
    _, sv, vt = np.linalg.svd(rows_all[:, seen] / scale[seen], full_matrices=False)
    weak = np.flatnonzero(sv < SEE_TOL * sv[0])
    for k in weak:  # each unseen direction: the parameter it is mostly made of
        col = int(seen[int(np.argmax(np.abs(vt[k])))])
        if col < len(base.names) and base.names[col] not in blind:
            blind.append(base.names[col])
    if blind or np.any(zero):
        rank = int(np.sum(sv >= SEE_TOL * sv[0]))
        raise InputError(
            f"LOG: the excitation is too poor (regressor rank {rank} of {len(scale)}); it cannot see: "
            f"{'; '.join(blind)}; run the excitation of ddrobot excite"
        )
    condition = float(sv[0] / sv[-1])
    # weighted least squares: one noise level per motor from an ordinary fit
    sigma = np.ones(n)
    for _ in range(2):
        w = (keep / sigma).astype(float)
        a_mat = (yb * w[:, :, None]).reshape(-1, yb.shape[2])
        rhs = (b * w).reshape(-1)
        est = np.linalg.lstsq(a_mat, rhs, rcond=None)[0]
        res = b - yb @ est
        sigma = np.array(
            [np.sqrt(np.sum((res[:, i] ** 2)[keep[:, i]]) / max(keep[:, i].sum() - 1, 1)) for i in range(n)]
        )
    w = (keep / sigma).astype(float)
    a_mat = (yb * w[:, :, None]).reshape(-1, yb.shape[2])
    dof = max(a_mat.shape[0] - a_mat.shape[1], 1)
    chi = float(np.sum(((b - yb @ est) * w) ** 2) / dof)
    std = np.sqrt(np.diag(chi * np.linalg.inv(a_mat.T @ a_mat)))
    # the physically consistent estimate, in all parameters
    full_rows = (y * w[:, :, None]).reshape(-1, reg.size + n_extra)
    fr = scenario["plant"]["friction"]
    prior = reg.parameters(nominal, fr["coulomb"], fr["viscous"])
    full = _consistent(reg, base, full_rows, (b * w).reshape(-1), prior, regularization)
    modes, frf, first, locked = {}, {}, None, []
    link = None
    if move is not None and move.flex_motors:
        modes, frf = _modes(frame, move, fs, torque, full, reg, mode_min_hz)
        plausible = all(m.residual < 0.3 and m.anti_resonance_hz < 0.25 * fs for m in modes.values())
        if modes and len(modes) == n and twist_correction and plausible:
            # the link side lags the encoder by the spring's twist K⁻¹ τ_spring (quasi-static: the
            # excitation's band is far below the mode): refit on θ_link = θ − K⁻¹ (τ − J θ̈ − τ_f)
            k = np.array([modes[i].stiffness for i in range(n)])
            j_r = np.array([modes[i].rotor_inertia for i in range(n)])
            for _ in range(2):
                fc, fv = full[reg.n_body + n : reg.n_body + 2 * n], full[reg.n_body + 2 * n : reg.size]
                spring = tau_f - j_r * ddth - fc * friction_cols[:, :n] - fv * dth
                th_l = th_f - spring / k
                dth_l = np.gradient(th_l, dt, axis=0)
                link = (th_l, dth_l, np.gradient(dth_l, dt, axis=0))
                y = regressor(fit, link)
                yb = y[:, :, columns]
                a_mat = (yb * w[:, :, None]).reshape(-1, yb.shape[2])
                est = np.linalg.lstsq(a_mat, (b * w).reshape(-1), rcond=None)[0]
                res = b - yb @ est
                chi = float(np.sum((res * w) ** 2) / dof)
                std = np.sqrt(np.diag(chi * np.linalg.inv(a_mat.T @ a_mat)))
                full_rows = (y * w[:, :, None]).reshape(-1, reg.size + n_extra)
                full = _consistent(reg, base, full_rows, (b * w).reshape(-1), prior, regularization, j_r)
        if modes and len(modes) == n:
            first, locked = _locked_rotor(reg, full, modes, nominal)
    residual = np.array([np.sqrt(np.mean(res[:, i][keep[:, i]] ** 2)) for i in range(n)])
    predicted = regressor(hold, link) @ full
    ripple_est = full[reg.size :]
    full = full[: reg.size]
    moving = np.abs(dth[hold]) >= min_speed
    err = predicted - tau_f[hold]
    holdout_rms = np.array([np.sqrt(np.mean(err[:, i][moving[:, i]] ** 2)) for i in range(n)])
    return Identification(
        reg,
        base,
        est[: len(base.names)],
        std[: len(base.names)],
        base.of(full),
        full,
        ripple_est,
        condition,
        residual,
        holdout_rms,
        {"t": t[hold], "measured": tau_f[hold], "predicted": predicted},
        modes,
        frf,
        first,
        locked, dt=dt)


def _ripple_wavenumbers(scenario: dict[str, Any], robot: Any) -> np.ndarray:
    rp = scenario["plant"]["ripple"]
    linear = np.array([kind == "prismatic" for kind in robot.joint_kinds])
    return np.where(linear, 2 * np.pi * rp["cycles_per_m"], rp["cycles_per_rev"])


def _pseudo_inertia(phi: Any) -> Any:
    """The 4 × 4 pseudo-inertia of a body's parameters (m, h, I about the frame origin), as cvxpy."""
    import cvxpy as cp

    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (phi[k] for k in range(10))
    i_mat = cp.bmat([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    h = cp.reshape(cp.hstack([hx, hy, hz]), (3, 1), order="F")
    sigma = 0.5 * cp.trace(i_mat) * np.eye(3) - i_mat
    return cp.bmat([[sigma, h], [h.T, cp.reshape(m, (1, 1), order="F")]])


def _consistent(
    reg: MotorRegressor,
    base: BaseParameters,
    a_mat: np.ndarray,
    rhs: np.ndarray,
    prior: np.ndarray,
    regularization: float,
    rotors: np.ndarray | None = None,
) -> np.ndarray:
    """min ‖A p − b‖² + λ ‖(p − p_prior) / s‖² subject to every body's pseudo-inertia ⪰ ε I (and
    mass > 0 where the prior has it), rotors and friction ≥ 0 (cvxpy; Wensing, Kim, Slotine 2017)."""
    import cvxpy as cp

    n_extra = a_mat.shape[1] - reg.size
    k_mat = np.zeros((len(base.independent) + n_extra, a_mat.shape[1]))  # (base, extra) = K p
    k_mat[: len(base.independent), : reg.size] = base.matrix
    k_mat[len(base.independent) :, reg.size :] = np.eye(n_extra)
    a_b = a_mat[:, np.concatenate([base.independent, reg.size + np.arange(n_extra)])]  # A p = A_b K p
    scale = np.maximum(np.linalg.norm(a_b, axis=0), 1e-300)
    _, r = np.linalg.qr(a_b / scale)  # well conditioned: the base regressor, columns normalized
    u_ls = np.linalg.lstsq(a_b / scale, rhs, rcond=None)[0]
    norm = max(float(np.linalg.norm(r @ u_ls)), 1e-300)  # ‖A p − b‖² = ‖R (u − u_ls)‖² + const
    p = cp.Variable(a_mat.shape[1])  # the regressor's parameters, then unconstrained extra columns
    prior = np.concatenate([prior, np.zeros(n_extra)])
    # the pull acts on the regressor's parameters only: the extra columns (the ripple, N m or N) are
    # seen by the data (the excitation check) and have no URDF value to be pulled to
    weight = np.concatenate([1.0 / np.maximum(np.abs(prior[: reg.size]), 1e-2), np.zeros(n_extra)])
    u = cp.multiply(scale, k_mat @ p)
    objective = cp.sum_squares((r / norm) @ u - (r / norm) @ u_ls) + regularization * cp.sum_squares(
        cp.multiply(weight, p - prior)
    )
    cons = []
    for k in range(len(reg.bodies)):
        body = p[10 * k : 10 * k + 10]
        mass = prior[10 * k]
        eps = 1e-9 if mass <= 0 else 1e-7 * mass * 1e-2
        cons.append(_pseudo_inertia(body) >> eps * np.eye(4))
    cons.append(p[reg.n_body : reg.size] >= 0)
    if rotors is not None:  # the rotors the FRF sees; what the torques cannot split goes to the links
        cons.append(p[reg.n_body : reg.n_body + reg.n] == rotors)
    problem = cp.Problem(cp.Minimize(objective), cons)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        problem.solve(solver=cp.SCS, eps=1e-9, max_iters=200000)
    if p.value is None:
        raise InputError(f"identify: the physically consistent estimate failed ({problem.status})")
    return np.asarray(p.value, dtype=float)


def _modes(
    frame: pd.DataFrame,
    move: Any,
    fs: float,
    torque: str,
    full: np.ndarray,
    reg: MotorRegressor,
    mode_min_hz: float,
) -> tuple[dict[int, Any], dict[int, Any]]:
    from ddrobot.frf import fit_two_inertia, frequency_response

    t = frame["t"].to_numpy(dtype=float)
    period = int(round(move.flex_period_s * fs))
    if 1.0 / move.flex_period_s > mode_min_hz / 4:
        raise InputError(
            f"LOG: the multisine period {move.flex_period_s:g} s resolves {1 / move.flex_period_s:g} Hz, "
            f"coarser than a quarter of the lowest mode sought ({mode_min_hz:g} Hz): lengthen "
            "trajectory.flex_period_s"
        )
    modes, frfs = {}, {}
    lines = move.lines_hz()
    robot = reg.robot
    m_rigid = robot.mass_matrix(robot.neutral())
    for i, (t0, t1) in move.segments().items():
        sel = (t >= t0 + move.flex_period_s - 1e-9) & (t < t1 - 1e-9)  # the first period settles
        if t[-1] < t1 - 1e-9 or sel.sum() < 2 * period:
            raise InputError(
                f"LOG: {t[-1]:.4g} s is too short for motor {i + 1}'s multisine segment (to "
                f"{t1:.4g} s; 2 whole periods of {move.flex_period_s:g} s are needed)"
            )
        u = frame[f"{torque}.m{i + 1}"].to_numpy(dtype=float)[sel]
        y = frame[f"theta_encoder.m{i + 1}"].to_numpy(dtype=float)[sel]
        ref = f"ddtheta_ref.m{i + 1}"
        r = frame[ref].to_numpy(dtype=float)[sel] if ref in frame else None
        n_per = (len(u) // period) * period
        f, g, coh = frequency_response(u[:n_per], y[:n_per], fs, period, None if r is None else r[:n_per])
        idx = np.round(lines * move.flex_period_s).astype(int)
        idx = idx[idx < len(f)]
        j_total = float(m_rigid[i, i])
        viscous = float(full[reg.n_body + 2 * reg.n + i])
        modes[i] = fit_two_inertia(f[idx], g[idx], coh[idx], 1.0 / fs, j_total, viscous)
        frfs[i] = (f[idx], g[idx], coh[idx])
    return modes, frfs


def _locked_rotor(
    reg: MotorRegressor, full: np.ndarray, modes: dict[int, Any], nominal: Any
) -> tuple[float, list[float]]:
    """The locked-rotor modes (Hz) of the identified link side (the consistent rigid model less the
    fitted rotors) on the fitted springs, at the neutral configuration."""
    link = _model_from(reg, full, nominal, rotors=np.zeros(reg.n))
    m = link.mass_matrix(nominal.neutral())
    k = np.diag([modes[i].stiffness for i in range(reg.n)])
    w2 = np.sort(np.real(np.linalg.eigvals(np.linalg.solve(m, k))))
    hz = [float(np.sqrt(max(v, 0.0)) / (2 * np.pi)) for v in w2]
    return hz[0], hz


def identified_urdf(reg: MotorRegressor, full: np.ndarray) -> str:
    """The robot's URDF with each moving body's identified inertial on its joint's child link (in
    the joint frame) and every link fixed to it (the wafer, a payload) without one: a rigid payload
    is not separable from its link, so the body carries both."""
    from ddrobot.model import prepare_urdf
    from ddrobot.regressor import BODY_PARAMETERS  # noqa: F401 - the order below

    xml = reg.robot.spec.urdf_xml
    root = ET.fromstring(xml)
    joints = {j.get("name"): j for j in root.iter("joint") if j.find("parent") is not None}
    locked = set(reg.robot.spec.locked_joints)
    children: dict[str, list[ET.Element]] = {}
    for j in joints.values():
        children.setdefault(str(j.find("parent").get("link")), []).append(j)
    links = {link.get("name"): link for link in root.iter("link")}

    def fixed_below(link: str) -> list[str]:
        out = []
        for j in children.get(link, []):
            if j.get("type") == "fixed" or j.get("name") in locked:
                child = str(j.find("child").get("link"))
                out += [child, *fixed_below(child)]
        return out

    for k, body in enumerate(reg.bodies):
        phi = full[10 * k : 10 * k + 10]
        child = str(joints[body].find("child").get("link"))
        for name in fixed_below(child):
            for elem in links[name].findall("inertial"):
                links[name].remove(elem)
        link = links[child]
        for elem in link.findall("inertial"):
            link.remove(elem)
        m = float(phi[0])
        if m <= 1e-12:
            continue
        c = phi[1:4] / m
        ixx, ixy, iyy, ixz, iyz, izz = phi[4:10]
        origin = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        at_com = origin - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))  # parallel axis, to the CoM
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", {"xyz": " ".join(repr(float(v)) for v in c), "rpy": "0 0 0"})
        ET.SubElement(inertial, "mass", {"value": repr(m)})
        ET.SubElement(
            inertial,
            "inertia",
            {
                "ixx": repr(float(at_com[0, 0])),
                "ixy": repr(float(at_com[0, 1])),
                "ixz": repr(float(at_com[0, 2])),
                "iyy": repr(float(at_com[1, 1])),
                "iyz": repr(float(at_com[1, 2])),
                "izz": repr(float(at_com[2, 2])),
            },
        )
    text = ET.tostring(root, encoding="unicode")
    prepare_urdf(text, reg.robot.spec.locked_joints)  # parses
    return (
        '<?xml version="1.0"?>\n<!-- ddrobot identify: identified inertials (docs/identification.md) -->\n'
        + text
    )


def _model_from(reg: MotorRegressor, full: np.ndarray, nominal: Any, rotors: np.ndarray | None = None) -> Any:
    from ddrobot.model import RobotModel

    spec = nominal.spec
    j = full[reg.n_body : reg.n_body + reg.n] if rotors is None else rotors
    return RobotModel.from_urdf(
        spec.urdf_path,
        urdf_xml=identified_urdf(reg, full),
        rotor_inertia=tuple(j),
        drive=spec.drive,
        tool_frame=spec.tool_frame,
        locked_joints=spec.locked_joints,
    )


def identify_to_folder(
    log: str | Path,
    out: str | Path,
    scenario_file: str | None = None,
    overrides: tuple[str, ...] = (),
    **options: Any,
) -> dict[str, Any]:
    """Run :func:`identify` on a log and write identified.urdf, identified.toml, identification.json,
    torque.png and frf.png to ``out``; returns the JSON's contents."""
    import tomli_w

    from ddrobot.atomic import atomic_write_text

    frame, scenario, torque = read_identification_log(log, scenario_file, overrides)
    result = identify(frame, scenario, torque, **options)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    reg, n = result.regressor, result.regressor.n
    atomic_write_text(out / "identified.urdf", identified_urdf(reg, result.full))
    rotors = result.full[reg.n_body : reg.n_body + n]
    coulomb = result.full[reg.n_body + n : reg.n_body + 2 * n]
    viscous = result.full[reg.n_body + 2 * n :]
    fragment: dict[str, Any] = {
        "controller": {
            "model": {
                "urdf": "identified.urdf",
                "rotor_inertia": rotors.tolist(),
                "mass_scale": 1.0,
                "payload_mass": 0.0,
                "payload_inertia": 0.0,
            }
        },
        "plant": {"friction": {"coulomb": coulomb.tolist(), "viscous": viscous.tolist()}},
    }
    if result.modes and result.first_mode_hz:
        k = np.array([result.modes[i].stiffness for i in range(n)])
        c = np.array(
            [
                2
                * result.modes[i].damping
                * 2
                * np.pi
                * result.modes[i].anti_resonance_hz
                * result.modes[i].load_inertia
                for i in range(n)
            ]
        )
        w1 = 2 * np.pi * result.first_mode_hz
        fragment["plant"]["flex"] = {
            "stiffness": k.tolist(),
            "frequency_hz": result.first_mode_hz,
            "damping": float(np.mean(c * w1 / (2 * k))),
        }
        fragment["controller"]["feedforward"] = {"frequency_hz": result.first_mode_hz}
    header = (
        "# ddrobot identify: the identified model (docs/identification.md). [controller.model] is the\n"
        "# controller's model; [plant.*] the identified drive (flex, friction) for a simulation of it.\n"
    )
    atomic_write_text(out / "identified.toml", header + tomli_w.dumps(fragment))
    info = {
        "schema": "ddrobot.identification/1",
        "log": str(log),
        "torque_column": torque,
        "regressor_condition_number": result.condition,
        "base_parameters": {
            name: {"least_squares": float(v), "std_error": float(s), "consistent": float(cv)}
            for name, v, s, cv in zip(
                result.base.names, result.base_ls, result.base_std, result.base_consistent, strict=True
            )
        },
        "parameters": {name: float(v) for name, v in zip(reg.names, result.full, strict=True)},
        "rotor_inertia": rotors.tolist(),
        "coulomb": coulomb.tolist(),
        "viscous": viscous.tolist(),
        "residual_rms_Nm": result.residual_rms.tolist(),
        "holdout_rms_Nm": result.holdout_rms.tolist(),
        "holdout_torque_rms_Nm": np.sqrt(np.mean(result.holdout["measured"] ** 2, axis=0)).tolist(),
        "modes": {f"m{i + 1}": m.__dict__ for i, m in result.modes.items()},
        "first_mode_hz": result.first_mode_hz,
        "locked_rotor_modes_hz": result.locked_rotor_hz,
    }
    atomic_write_text(out / "identification.json", json.dumps(info, indent=2))
    _plots(result, out)
    return info


def _plots(result: Identification, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = result.regressor.n
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True, squeeze=False)
    h = result.holdout
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(h["t"], h["measured"][:, i], label="measured (filtered)")
        ax.plot(h["t"], h["predicted"][:, i], "--", label="identified model")
        ax.set_ylabel(f"τ m{i + 1}, N m")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t, s (held-out part of the log)")
    fig.tight_layout()
    fig.savefig(out / "torque.png", dpi=110)
    plt.close(fig)
    if not result.frf:
        return
    from ddrobot.frf import two_inertia_response

    fig, axes = plt.subplots(3, len(result.frf), figsize=(5 * len(result.frf), 7), squeeze=False)
    for col, (i, (f, g, coh)) in enumerate(sorted(result.frf.items())):
        m = result.modes[i]
        model = two_inertia_response(f, m.rotor_inertia + m.load_inertia, m.anti_resonance_hz, m.damping,
                                     m.resonance_hz, result.dt or None)  # fmt: skip
        axes[0, col].loglog(f, np.abs(g), ".", ms=3, label="measured")
        axes[0, col].loglog(
            f, np.abs(model), label=f"two-inertia: {m.anti_resonance_hz:.1f} / {m.resonance_hz:.0f} Hz"
        )
        axes[0, col].set_title(f"motor {i + 1}: torque → encoder")
        axes[0, col].legend(fontsize=8)
        axes[0, col].set_ylabel("|G|, rad/(N m)")
        axes[1, col].semilogx(f, np.degrees(np.unwrap(np.angle(g))), ".", ms=3)
        axes[1, col].semilogx(f, np.degrees(np.unwrap(np.angle(model))))
        axes[1, col].set_ylabel("phase, °")
        axes[2, col].semilogx(f, coh, ".", ms=3)
        axes[2, col].set_ylabel("coherence")
        axes[2, col].set_xlabel("Hz")
    fig.tight_layout()
    fig.savefig(out / "frf.png", dpi=110)
    plt.close(fig)
