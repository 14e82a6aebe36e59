"""Identification trajectories: a finite Fourier series per motor (Swevers et al. 1997) whose
coefficients minimize the condition number of the base-parameter regressor, then one band-limited
multisine segment per motor for the flexible mode (docs/identification.md).

``trajectory.kind = "fourier"`` plays it (:class:`FourierMove`): with ω_f = 2π ``frequency_hz``,

    θ_i(t) = offset_i + Σ_l [ a_il / (ω_f l) sin(ω_f l t) + b_il / (ω_f l) (1 − cos(ω_f l t)) ]

(a = ``sine``, b = ``cosine``, rad/s, one row per motor) for ``periods`` periods, starting and ending
at rest (Σ_l a_il = 0, Σ_l l b_il = 0); then, motor after motor, a periodic multisine in the
acceleration, Σ_k A_k cos(ω_k τ + φ_k) on the lines k / ``flex_period_s`` inside ``flex_band_hz``
with Schroeder phases and RMS ``flex_acceleration`` (rad/s²), faded in and out over one period by a
C² smoothstep, ``flex_periods`` periods at full amplitude. Every derivative is analytic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot.errors import InputError
from ddrobot.model import RobotModel
from ddrobot.trajectory import Reference

__all__ = ["FOURIER_KEYS", "FourierMove", "design_excitation", "fourier_move", "joint_bounds"]

FOURIER_KEYS = (
    "kind",
    "frequency_hz",
    "periods",
    "offset",
    "sine",
    "cosine",
    "flex_band_hz",
    "flex_period_s",
    "flex_periods",
    "flex_acceleration",
    "settle_s",
)


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """10 s³ − 15 s⁴ + 6 s⁵ on [0, 1] and its first two derivatives in s (0 and 1 outside)."""
    s = np.clip(s, 0.0, 1.0)
    inside = (s > 0) & (s < 1)
    w = s**3 * (10 - 15 * s + 6 * s**2)
    dw = np.where(inside, 30 * s**2 * (1 - s) ** 2, 0.0)
    ddw = np.where(inside, 60 * s * (1 - s) * (1 - 2 * s), 0.0)
    return w, dw, ddw


@dataclass(frozen=True)
class FourierMove:
    """The identification move (module docstring). Arrays: ``offset`` (n,) rad (m), ``sine`` and
    ``cosine`` (n, H) rad/s (m/s), ``flex_acceleration`` (n,) rad/s² (0: no segment for that motor)."""

    frequency_hz: float
    periods: int
    offset: np.ndarray
    sine: np.ndarray
    cosine: np.ndarray
    flex_band_hz: tuple[float, float] = (4.0, 600.0)
    flex_period_s: float = 0.5
    flex_periods: int = 6
    flex_acceleration: np.ndarray | None = None
    kind: str = "fourier"

    @property
    def fourier_duration(self) -> float:
        """s: the Fourier part."""
        return self.periods / self.frequency_hz

    @property
    def segment_duration(self) -> float:
        """s: one motor's multisine segment, fades included."""
        return (self.flex_periods + 2) * self.flex_period_s

    @property
    def flex_motors(self) -> tuple[int, ...]:
        """The motors that get a multisine segment, in order."""
        if self.flex_acceleration is None:
            return ()
        return tuple(int(i) for i in np.flatnonzero(np.asarray(self.flex_acceleration) > 0))

    @property
    def duration(self) -> float:
        """s."""
        return self.fourier_duration + len(self.flex_motors) * self.segment_duration

    def segments(self) -> dict[int, tuple[float, float]]:
        """Per motor with a segment: the start and end (s) of its full-amplitude periods."""
        out = {}
        for k, i in enumerate(self.flex_motors):
            t0 = self.fourier_duration + k * self.segment_duration + self.flex_period_s
            out[i] = (t0, t0 + self.flex_periods * self.flex_period_s)
        return out

    def lines_hz(self) -> np.ndarray:
        """The multisine's frequencies, Hz (multiples of 1 / flex_period_s inside the band)."""
        df = 1.0 / self.flex_period_s
        k = np.arange(int(np.ceil(self.flex_band_hz[0] / df)), int(np.floor(self.flex_band_hz[1] / df)) + 1)
        return k[k > 0] * df

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        n = robot.nq
        for name, value in (("offset", self.offset), ("sine", self.sine), ("cosine", self.cosine)):
            if len(value) != n:
                raise InputError(
                    f"trajectory.{name}: {len(value)} rows; the robot has {n} motors "
                    f"({', '.join(robot.motor_names)})"
                )
        if self.flex_acceleration is not None and len(self.flex_acceleration) != n:
            raise InputError(
                f"trajectory.flex_acceleration: {len(self.flex_acceleration)} values; "
                f"the robot has {n} motors"
            )

    def fourier(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇, θ̈ of the Fourier part at ``t`` (s, inside it), each (N, n)."""
        w = 2 * np.pi * self.frequency_hz
        harmonics = np.arange(1, self.sine.shape[1] + 1)
        arg = np.outer(t, w * harmonics)  # (N, H)
        s, c = np.sin(arg), np.cos(arg)
        a, b = self.sine, self.cosine  # (n, H)
        theta = self.offset + (s @ (a / (w * harmonics)).T) + ((1 - c) @ (b / (w * harmonics)).T)
        dtheta = c @ a.T + s @ b.T
        ddtheta = -(s @ (a * w * harmonics).T) + c @ (b * w * harmonics).T
        return theta, dtheta, ddtheta

    def multisine(self, tau: np.ndarray, rms: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration of one segment at its local time ``tau`` (s)."""
        f = self.lines_hz()
        om = 2 * np.pi * f
        k = np.arange(1, len(f) + 1)
        phase = -np.pi * k * (k - 1) / len(f)  # Schroeder: a low crest factor
        amp = rms * np.sqrt(2.0 / len(f))
        arg = np.outer(tau, om) + phase
        p = -(np.cos(arg) @ (amp / om**2))
        dp = np.sin(arg) @ (amp / om)
        ddp = np.cos(arg) @ np.full(len(f), amp)
        period, total = self.flex_period_s, self.segment_duration
        up, dup, ddup = _smoothstep(tau / period)
        down, ddown, dddown = _smoothstep((total - tau) / period)
        w = up * down
        dw = dup * down / period - up * ddown / period
        ddw = ddup * down / period**2 - 2 * dup * ddown / period**2 + up * dddown / period**2
        return w * p, dw * p + w * dp, ddw * p + 2 * dw * dp + w * ddp

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        from ddrobot.moves import _times, tool_positions

        t = _times(t)
        self.check(robot, t)
        n = robot.nq
        tf = self.fourier_duration
        theta, dtheta, ddtheta = (np.zeros((len(t), n)) for _ in range(3))
        inside = t < tf
        theta[inside], dtheta[inside], ddtheta[inside] = self.fourier(t[inside])
        theta[~inside] = self.fourier(np.array([tf]))[0][0]  # at rest where the Fourier part ends
        for k, i in enumerate(self.flex_motors):
            t0 = tf + k * self.segment_duration
            seg = (t >= t0) & (t < t0 + self.segment_duration)
            p, dp, ddp = self.multisine(t[seg] - t0, float(self.flex_acceleration[i]))
            theta[seg, i] += p
            dtheta[seg, i] += dp
            ddtheta[seg, i] += ddp
        return Reference(
            t=t, theta=theta, dtheta=dtheta, ddtheta=ddtheta, tool_position=tool_positions(robot, theta)
        )

    def table(self) -> dict[str, Any]:
        """The move as a scenario's ``trajectory`` table."""
        out: dict[str, Any] = {
            "kind": "fourier",
            "frequency_hz": float(self.frequency_hz),
            "periods": int(self.periods),
            "offset": [float(v) for v in self.offset],
            "sine": [[float(v) for v in row] for row in self.sine],
            "cosine": [[float(v) for v in row] for row in self.cosine],
        }
        if self.flex_motors:
            out |= {
                "flex_band_hz": [float(v) for v in self.flex_band_hz],
                "flex_period_s": float(self.flex_period_s),
                "flex_periods": int(self.flex_periods),
                "flex_acceleration": [float(v) for v in self.flex_acceleration],
            }
        return out


def _matrix(name: str, value: Any) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        m = np.array([])
    if m.ndim != 2 or m.size == 0 or not np.all(np.isfinite(m)):
        raise InputError(
            f"trajectory.{name}: {value!r} is not allowed; a list of rows (one per motor) of "
            "finite numbers, one per harmonic (rad/s)"
        )
    return m


def fourier_move(settings: Mapping[str, Any]) -> FourierMove:
    """A :class:`FourierMove` from a scenario's ``trajectory`` table (module docstring)."""
    from ddrobot.cartesian import CARTESIAN_KEYS
    from ddrobot.moves import JOINT_KEYS, LIFT_KEYS
    from ddrobot.trajectory import TRAJECTORY_KEYS, _number

    others = set(TRAJECTORY_KEYS) | set(JOINT_KEYS) | set(CARTESIAN_KEYS) | set(LIFT_KEYS)
    for key in settings:
        if key not in FOURIER_KEYS and key not in others:
            raise InputError(
                f"trajectory.{key}: unknown key for a fourier move; allowed: {', '.join(FOURIER_KEYS)}"
            )
    if "sine" not in settings or "cosine" not in settings or "offset" not in settings:
        raise InputError(
            "trajectory: a fourier move needs offset, sine and cosine (ddrobot excite writes them)"
        )
    sine, cosine = _matrix("sine", settings["sine"]), _matrix("cosine", settings["cosine"])
    if sine.shape != cosine.shape:
        raise InputError(
            f"trajectory.cosine: shape {cosine.shape} differs from trajectory.sine's {sine.shape}"
        )
    offset = np.array(
        [_number(f"trajectory.offset[{i}]", v, "rad") for i, v in enumerate(settings["offset"])]
    )
    if len(offset) != len(sine):
        raise InputError(f"trajectory.offset: {len(offset)} values; trajectory.sine has {len(sine)} rows")
    freq = _number("trajectory.frequency_hz", settings.get("frequency_hz", 0.1), "Hz")
    periods = settings.get("periods", 1)
    if not isinstance(periods, int) or isinstance(periods, bool) or periods < 1 or freq <= 0:
        raise InputError(
            f"trajectory.periods: {periods!r} is not allowed; a whole number ≥ 1 (and frequency_hz > 0)"
        )
    h = np.arange(1, sine.shape[1] + 1)
    if np.any(np.abs(sine.sum(axis=1)) > 1e-9) or np.any(np.abs(cosine @ h) > 1e-9):
        raise InputError(
            "trajectory.sine: the series must start at rest (Σ sine = 0 and Σ l cosine_l = 0 per motor)"
        )
    accel = settings.get("flex_acceleration")
    flex = (
        None
        if accel is None
        else np.array([_number("trajectory.flex_acceleration", v, "rad/s²") for v in accel])
    )
    if flex is not None and (len(flex) != len(offset) or np.any(flex < 0)):
        raise InputError(
            f"trajectory.flex_acceleration: {list(accel)!r} is not allowed; one value ≥ 0 per motor"
        )
    band = settings.get("flex_band_hz", [4.0, 600.0])
    if not (isinstance(band, list) and len(band) == 2 and 0 < band[0] < band[1]):
        raise InputError(f"trajectory.flex_band_hz: {band!r} is not allowed; [low, high] Hz, 0 < low < high")
    period = _number("trajectory.flex_period_s", settings.get("flex_period_s", 0.5), "s")
    flex_periods = settings.get("flex_periods", 6)
    if period <= 0 or not isinstance(flex_periods, int) or flex_periods < 1:
        raise InputError("trajectory.flex_periods: a whole number ≥ 1 with flex_period_s > 0")
    return FourierMove(
        freq,
        int(periods),
        offset,
        sine,
        cosine,
        (float(band[0]), float(band[1])),
        period,
        int(flex_periods),
        flex,
    )


# ----------------------------------------------------------------------------- the design
@dataclass(frozen=True)
class Design:
    """An optimized excitation: the move and its figures."""

    move: FourierMove
    condition: float  # of the column-normalized base regressor on the design grid
    condition_raw: float  # unnormalized
    base_names: tuple[str, ...]
    peak_torque: np.ndarray  # N m per motor, rigid body + nominal friction
    peak_velocity: np.ndarray  # rad/s per joint


def design_excitation(
    scenario: dict[str, Any],
    *,
    harmonics: int = 5,
    frequency_hz: float = 0.2,
    periods: int = 4,
    torque_fraction: float = 0.5,
    max_velocity: float = 2.0,
    max_excursion: float = 0.6,
    flex_acceleration: float = 20.0,
    flex_band_hz: tuple[float, float] = (4.0, 600.0),
    flex_period_s: float = 0.5,
    flex_periods: int = 6,
    maxiter: int = 60,
    seed: int = 0,
    grid: int = 120,
) -> Design:
    """Optimize the Fourier coefficients (scipy SLSQP) for the condition number of the base
    regressor, on a grid of ``grid`` points per period, centred on ``RobotModel.neutral()``, with
    every bound in the joint's own units (rad or m, :func:`joint_bounds`):

    - inside the URDF's position limits (less a margin) and, on a revolute joint, ±``max_excursion``
      rad about the neutral configuration (a prismatic joint uses its whole travel);
    - |q̇| ≤ min(URDF velocity limit, ``max_velocity``) (rad/s or m/s);
    - |τ| ≤ ``torque_fraction`` × the plant's torque limit (N m or N; rigid body of the scenario's
      plant, gravity included, with its nominal friction) and the joints' rigid-body torques within
      ``torque_fraction`` × the URDF's effort limits.

    Each motor's multisine segment gets RMS ``flex_acceleration`` (rad/s² or m/s²) or less: as much
    as keeps every motor's torque (and every joint's effort) within the same fractions at the rest
    configuration where the segments play. The sampled move passes ``moves.check_limits``.
    """
    import scipy.optimize

    from ddrobot.regressor import MotorRegressor, base_parameters
    from ddrobot.simulation import build_robot

    robot = build_robot(scenario, controller=False)
    reg = MotorRegressor(robot)
    base = base_parameters(reg)
    fr = scenario["plant"]["friction"]
    p_nom = reg.parameters(robot, fr["coulomb"], fr["viscous"])
    n, h = robot.nq, harmonics
    w = 2 * np.pi * frequency_hz
    lh = np.arange(1, h + 1)
    t = np.arange(grid) / (grid * frequency_hz)
    offset = robot.neutral()
    lo_q, hi_q, vmax, effort = joint_bounds(robot, max_excursion, max_velocity)
    effort = torque_fraction * effort
    limit = torque_fraction * np.asarray(scenario["plant"]["torque_limit"], dtype=float) * np.ones(n)
    t_inv = np.linalg.inv(robot.T).T  # τ_q = T⁻ᵀ τ_θ (virtual work)
    body = np.zeros(reg.size)
    body[: reg.n_body] = p_nom[: reg.n_body]  # the links alone: the joints' efforts (RNEA's)
    arg = np.outer(t, w * lh)
    s, c = np.sin(arg), np.cos(arg)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = x[: n * h].reshape(n, h), x[n * h :].reshape(n, h)
        return a, b

    def states(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b = unpack(x)
        theta = offset + s @ (a / (w * lh)).T + (1 - c) @ (b / (w * lh)).T
        return theta, c @ a.T + s @ b.T, -(s @ (a * w * lh).T) + c @ (b * w * lh).T

    def regressor(x: np.ndarray) -> np.ndarray:
        return reg(*states(x)).reshape(-1, reg.size)

    def cost(x: np.ndarray) -> float:
        yb = regressor(x)[:, base.independent]
        yb = yb / np.maximum(np.linalg.norm(yb, axis=0), 1e-300)
        ev = np.linalg.eigvalsh(yb.T @ yb)  # σ² of yb: the Gram matrix is small (base × base)
        return float(0.5 * np.log(ev[-1] / max(ev[0], 1e-300)))

    # every constraint relative to its own bound: N m, N, rad and m weigh alike in SLSQP
    span = np.where(np.isfinite(hi_q - lo_q), hi_q - lo_q, 1.0)
    fin = np.isfinite

    def inequalities(x: np.ndarray) -> np.ndarray:
        theta, dtheta, ddtheta = states(x)
        q, dq = theta @ robot.T.T, dtheta @ robot.T.T
        y = reg(theta, dtheta, ddtheta)
        tau, tau_q = y @ p_nom, (y @ body) @ t_inv
        parts = [
            ((q - lo_q) / span)[:, fin(lo_q)].ravel(),
            ((hi_q - q) / span)[:, fin(hi_q)].ravel(),
            (1 - np.abs(dq) / vmax)[:, fin(vmax)].ravel(),
            (1 - np.abs(tau) / limit)[:, fin(limit)].ravel(),
            (1 - np.abs(tau_q) / effort)[:, fin(effort)].ravel(),
        ]
        return np.concatenate(parts)

    eq_matrix = np.zeros((2 * n, 2 * n * h))
    for i in range(n):
        eq_matrix[i, i * h : (i + 1) * h] = 1.0  # Σ a = 0: starts at rest
        eq_matrix[n + i, n * h + i * h : n * h + (i + 1) * h] = lh  # Σ l b = 0: no initial acceleration
    rng = np.random.default_rng(seed)
    best = None
    # a start of a sixth of each joint's half range (rad or m) at the fundamental
    half = 0.5 * np.where(np.isfinite(hi_q - lo_q), hi_q - lo_q, 2 * max_excursion)
    start_scale = np.tile(np.repeat(0.3 * half * w, h), 2)
    for _ in range(3):
        x0 = rng.normal(size=2 * n * h) * start_scale
        x0 -= eq_matrix.T @ np.linalg.lstsq(eq_matrix @ eq_matrix.T, eq_matrix @ x0, rcond=None)[0]
        for _shrink in range(30):  # a feasible start: shrink the amplitude until the limits hold
            if np.all(inequalities(x0) >= 0):
                break
            x0 *= 0.7
        res = scipy.optimize.minimize(
            cost,
            x0,
            method="SLSQP",
            constraints=[
                {"type": "eq", "fun": lambda x: eq_matrix @ x, "jac": lambda x: eq_matrix},
                {"type": "ineq", "fun": inequalities},
            ],
            options={"maxiter": maxiter, "ftol": 1e-6},
        )
        x = res.x
        if np.all(inequalities(x) >= -1e-6) and (best is None or cost(x) < best[0]):
            best = (cost(x), x)
    if best is None:
        raise InputError(
            "excite: no feasible excitation found inside the limits; lower --frequency-hz or "
            "raise --torque-fraction / --max-velocity"
        )
    x = best[1]
    a, b = unpack(x)
    move = FourierMove(frequency_hz, periods, offset, a, b, flex_band_hz, flex_period_s, flex_periods)
    if flex_acceleration > 0:
        rest = move.fourier(np.array([move.fourier_duration]))[0][0]  # where the segments play
        flex = _flex_amplitudes(
            move, robot, reg, p_nom, body, rest, float(flex_acceleration), limit, effort, (lo_q, hi_q)
        )
        move = FourierMove(
            frequency_hz, periods, offset, a, b, flex_band_hz, flex_period_s, flex_periods, flex
        )
    _check_sampled(move, robot, scenario)
    theta, dtheta, ddtheta = states(x)
    y = regressor(x)[:, base.independent]
    tau = reg(theta, dtheta, ddtheta) @ p_nom
    return Design(
        move=move,
        condition=float(np.exp(best[0])),
        condition_raw=float(np.linalg.cond(y)),
        base_names=base.names,
        peak_torque=np.abs(tau).max(axis=0),
        peak_velocity=np.abs(dtheta @ robot.T.T).max(axis=0),
    )


def joint_bounds(
    robot: RobotModel, max_excursion: float, max_velocity: float, margin: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per joint, in its own units (rad or m): the position bounds of the excitation (the URDF's
    limits less ``margin`` × the range, and ±``max_excursion`` rad about the neutral configuration
    on a revolute joint; a prismatic joint uses its whole travel, ±``max_excursion`` m where the
    URDF gives none), the velocity bound min(URDF, ``max_velocity``) and the URDF's effort limit."""
    lower, upper, vlim, effort = robot.joint_limits()
    q0 = robot.T @ robot.neutral()
    revolute = np.array([kind != "prismatic" for kind in robot.joint_kinds])
    bounded = np.isfinite(lower) & np.isfinite(upper)
    pad = np.where(bounded, margin * (upper - lower), 0.0)
    lo_urdf, hi_urdf = lower + pad, upper - pad
    around = revolute | ~bounded  # the excursion bound about the neutral configuration applies
    lo = np.where(around, np.maximum(lo_urdf, q0 - max_excursion), lo_urdf)
    hi = np.where(around, np.minimum(hi_urdf, q0 + max_excursion), hi_urdf)
    return lo, hi, np.minimum(vlim, max_velocity), effort


def _flex_amplitudes(
    move: FourierMove,
    robot: RobotModel,
    reg: Any,
    p_nom: np.ndarray,
    body: np.ndarray,
    rest: np.ndarray,
    target: float,
    limit: np.ndarray,
    effort: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """RMS acceleration of each motor's multisine: ``target`` or the largest that keeps every motor
    torque within ``limit``, every joint torque within ``effort`` and the joint inside ``bounds``
    (the segment's peaks at unit RMS, rigid body at the rest configuration ``rest``)."""
    tau_unit = np.arange(int(round(move.segment_duration / 2e-4))) * 2e-4
    p1, _, a1 = move.multisine(tau_unit, 1.0)
    peak_p, peak_a = float(np.abs(p1).max()), float(np.abs(a1).max())
    n = robot.nq
    zero = np.zeros((1, n))
    # at rest: gravity, and the torque per unit motor acceleration (columns), both from the regressor
    static = reg(rest[None], zero, zero)[0]  # (n, size)
    unit = reg(np.repeat(rest[None], n, axis=0), np.zeros((n, n)), np.eye(n)) - static  # (n, n, size)
    tau0, tau0_q = static @ p_nom, np.linalg.solve(robot.T.T, static @ body)
    mass = (unit @ p_nom).T  # motor torques per motor acceleration, rotors included
    mass_q = np.linalg.solve(robot.T.T, (unit @ body).T)  # the joints' torques (links alone)
    q_rest = robot.T @ rest
    out = np.zeros(n)
    for i in range(n):
        rms = [target]
        for tau_rest, per_acc, lim in ((tau0, mass[:, i], limit), (tau0_q, mass_q[:, i], effort)):
            room = lim - np.abs(tau_rest)
            on = np.abs(per_acc) > 0
            if np.any(room[on] <= 0):
                raise InputError(
                    f"excite: motor {i + 1}'s multisine has no torque left at the rest configuration; "
                    "raise --torque-fraction"
                )
            rms += list(room[on] / (np.abs(per_acc[on]) * peak_a))
        lo, hi = bounds
        travel = np.abs(robot.T[:, i]) > 0  # the joints this motor moves
        for j in np.flatnonzero(travel):
            room = min(q_rest[j] - lo[j], hi[j] - q_rest[j]) / abs(robot.T[j, i])
            if np.isfinite(room):
                rms.append(max(room, 0.0) / peak_p)
        out[i] = min(rms)
    return out


def _check_sampled(move: FourierMove, robot: RobotModel, scenario: dict[str, Any]) -> None:
    """The move at the servo rate inside the URDF's limits (``moves.check_limits``, as simulate
    checks it)."""
    from ddrobot.moves import check_limits

    dt = 1.0 / scenario["controller"]["rate_hz"]
    t = np.arange(int(round(move.duration / dt)) + 1) * dt
    check_limits(move.sample(t, robot), robot)


def write_excitation(
    design: Design, scenario: dict[str, Any], source: str | None, out: Path, overrides: list[str]
) -> dict[str, Path]:
    """``excitation.toml`` (a scenario: the source scenario with the move), ``reference.csv`` (t,
    theta_ref.m*, dtheta_ref.m*, ddtheta_ref.m* at the servo rate, for a real drive) and
    ``excitation.json`` (the design's figures)."""
    import json

    import pandas as pd
    import tomli_w

    from ddrobot.atomic import atomic_write_text
    from ddrobot.scenario import read_toml
    from ddrobot.simulation import build_robot

    out.mkdir(parents=True, exist_ok=True)
    base: dict[str, Any] = read_toml(Path(source), "scenario") if source else {}
    if source:
        robot_table = base.get("robot", {})
        if robot_table.get("urdf"):
            robot_table["urdf"] = str((Path(source).parent / robot_table["urdf"]).resolve())
    for text in overrides:  # the --set values are part of the excitation's scenario
        from ddrobot.scenario import parse_override

        key, value = parse_override(text)
        node = base
        for part in key[:-1]:
            node = node.setdefault(part, {})
        node[key[-1]] = value
    base["trajectory"] = design.move.table() | {"settle_s": 0.2}
    paths = {
        "scenario": out / "excitation.toml",
        "reference": out / "reference.csv",
        "design": out / "excitation.json",
    }
    atomic_write_text(
        paths["scenario"],
        "# ddrobot excite: the identification move (docs/identification.md)\n" + tomli_w.dumps(base),
    )
    robot = build_robot(scenario, controller=False)
    dt = 1.0 / scenario["controller"]["rate_hz"]
    t = np.arange(int(round(design.move.duration / dt)) + 1) * dt
    ref = design.move.sample(t, robot)
    cols: dict[str, np.ndarray] = {"t": t}
    for name, arr in (("theta_ref", ref.theta), ("dtheta_ref", ref.dtheta), ("ddtheta_ref", ref.ddtheta)):
        for i in range(robot.nq):
            cols[f"{name}.m{i + 1}"] = arr[:, i]
    atomic_write_text(paths["reference"], pd.DataFrame(cols).to_csv(index=False, float_format="%.12g"))
    info = {
        "schema": "ddrobot.excitation/1",
        "condition_number": design.condition,
        "condition_number_unscaled": design.condition_raw,
        "base_parameters": list(design.base_names),
        "peak_torque_Nm": design.peak_torque.tolist(),
        "peak_joint_velocity": design.peak_velocity.tolist(),
        "duration_s": design.move.duration,
        "fourier_s": design.move.fourier_duration,
        "flex_segments_s": {f"m{i + 1}": list(v) for i, v in design.move.segments().items()},
    }
    atomic_write_text(paths["design"], json.dumps(info, indent=2))
    return paths
