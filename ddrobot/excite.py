"""`ddrobot excite`: the design of an identification trajectory (:mod:`ddrobot.excitation`'s
Fourier series, its coefficients chosen for the condition number of the base-parameter regressor
within the joint limits, and the multisine strength per motor) and the files it writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot.errors import InputError
from ddrobot.excitation import FourierMove
from ddrobot.model import RobotModel
from ddrobot.ranges import Range

__all__ = [
    "OPTION_RANGES",
    "Design",
    "check_options",
    "design_excitation",
    "joint_bounds",
    "write_excitation",
]

# The allowed range of each option of design_excitation (``ddrobot excite``'s flags, `_` as `-`).
# periods ≥ 3: identify lets the first period settle and holds the last one out.
# harmonics × frequency_hz ≤ TOP_HARMONIC_HZ: the move stays quasi-static, far below the first
# mode and below identify's default 8 Hz low-pass (checked with the others).
TOP_HARMONIC_HZ = 5.0
FLEX_PERIOD_S, FLEX_PERIODS = 0.5, 6  # s, and full-amplitude periods of a motor's multisine segment
OPTION_RANGES: dict[str, Range] = {
    "harmonics": Range("", low=1.0, high=30.0, high_open=False, whole=True),
    "frequency_hz": Range("Hz", low=0.0, high=TOP_HARMONIC_HZ, low_open=True, high_open=False),
    "periods": Range("", low=3.0, high=1000.0, high_open=False, whole=True,
                     note="one settles, one is held out"),
    "torque_fraction": Range("of plant.torque_limit", low=0.0, high=1.0, low_open=True, high_open=False),
    "max_velocity": Range("rad/s (m/s on a prismatic joint)", low=0.0, low_open=True),
    "max_excursion": Range("rad (m on a prismatic joint without limits)", low=0.0, high=2 * np.pi,
                           low_open=True, high_open=False),
    "flex_acceleration": Range("rad/s² (m/s²)", low=0.0, note="0 = no multisine segments"),
    "maxiter": Range("", low=1.0, high=10000.0, high_open=False, whole=True),
}  # fmt: skip


def check_options(options: dict[str, Any], scenario: dict[str, Any] | None = None) -> None:
    """InputError naming the flag (``--frequency-hz``) of the first option of
    :func:`design_excitation` outside :data:`OPTION_RANGES`; with a scenario, also the length of the
    move at its servo rate (at most ``ranges.MAX_TICKS`` periods, as ``simulate`` allows)."""
    from ddrobot.ranges import MAX_TICKS, check_number

    for name, rng in OPTION_RANGES.items():
        if name in options:
            check_number(f"--{name.replace('_', '-')}", options[name], rng)
    h, f = options.get("harmonics", 5), options.get("frequency_hz", 0.2)
    if h * f > TOP_HARMONIC_HZ:
        raise InputError(
            f"--harmonics: {h} harmonics of --frequency-hz {f:g} Hz is not allowed; the top harmonic "
            f"{h * f:g} Hz must be ≤ {TOP_HARMONIC_HZ:g} Hz (quasi-static, below identify's low-pass)"
        )
    if scenario is None:
        return
    rate = scenario["controller"]["rate_hz"]
    fourier = options.get("periods", 4) / f
    segments = scenario["robot"]["rotor_inertia"] if options.get("flex_acceleration", 20.0) > 0 else []
    total = fourier + len(segments) * (FLEX_PERIODS + 2) * FLEX_PERIOD_S  # the segments, fades included
    if total * rate > MAX_TICKS - 1:
        raise InputError(
            f"--periods: {options.get('periods', 4)} periods of {1 / f:g} s (--frequency-hz {f:g}) is not "
            f"allowed; the whole move ({total:g} s) must last at most {MAX_TICKS:,} servo periods "
            f"({(MAX_TICKS - 1) / rate:g} s at controller.rate_hz = {rate:g} Hz)"
        )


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
    flex_period_s: float = FLEX_PERIOD_S,
    flex_periods: int = FLEX_PERIODS,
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
    configuration where the segments play. The sampled move passes ``references.check_limits``.
    """
    import scipy.optimize

    from ddrobot.regressor import MotorRegressor, base_parameters
    from ddrobot.robots import build_robot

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
    """The move at the servo rate inside the URDF's limits (``references.check_limits``, as simulate
    checks it)."""
    from ddrobot.references import check_limits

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
    from ddrobot.robots import build_robot
    from ddrobot.scenario import read_toml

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
