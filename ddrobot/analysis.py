"""``ddrobot analyze``: the frequency-domain view of the estimators and the loop.

Two linear views of one scenario, at rest: on the radial wafer arm at mid-stroke (r = 0.45 m) or
a given radius and direction, on any other robot at its neutral configuration (where the drive's
springs are set) or a configuration θ given per motor:

- each velocity estimate against the true velocity of a rigid unit-inertia axis (exact model, and
  with the scenario's model error): the filtered signal's phase lag, the observer's phase lead,
  the synthetic velocity's flat response;
- the closed loop of every feedback variant: the plant linearized (flexible drive, viscous
  friction; Coulomb friction and ripple are disturbances, not dynamics), discretized with its
  zero-order hold, closed with the controller's discrete estimators, disturbance observer, PD law
  and computation delay. Its poles say whether the variant is stable and which mode is least damped;
  broken at one motor's torque command (the other loops closed), its loop transfer L gives the gain,
  phase and delay margins (python-control on the sampled response) and the peaks of S and T.

Under gravity the rest is an equilibrium with load: the springs twisted by g, the motors holding
τ₀ = g (:meth:`Plant.equilibrium`). The plant is linearized there from the generated engine's
Jacobians (:func:`ddrobot.engine.linearize.linearize`), Coulomb slope zero (its gravity
stiffness ∂g/∂θ included, no term of ∂M⁻¹/∂θ times an unbalanced torque), and so is the computed
torque
τ = M̂(θ) v + ĥ + ĝ(θ) of the controller's model: δτ = M̂ δv + ∂(M̂ v₀ + ĝ)/∂θ δθ with
v₀ = M̂⁻¹(τ₀ − ĝ), the v that holds the arm.

N motors, revolute (rad, N m) or prismatic (m, N): every per-motor figure is a list of N values.
The wafer's figures (radial step, wafer compliance) are the radial arm's; other robots get the
tool frame's position (x, y, z) instead, under ``tool_*`` names.

The discrete coefficients of every block are exported for drive firmware.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
from scipy import signal

from controllers import FEEDBACK_VARIANTS, DiscreteSystem
from ddrobot import scenario as sc
from ddrobot.atomic import atomic_write
from ddrobot.disk import disk_figures, disk_margin_multiloop, disk_margin_siso
from ddrobot.engine.linearize import linearize
from ddrobot.errors import InputError
from ddrobot.kinematics import MID_STROKE_RADIUS
from ddrobot.margins import frd_margins
from ddrobot.plant import Friction, LoadDisturbance
from ddrobot.references import LIMIT_MARGIN
from ddrobot.results import write_json
from ddrobot.simulation import build_feedforward, build_plant, build_robot, build_servo, filters_reference

__all__ = [
    "ESTIMATE_NAMES",
    "analyze",
    "closed_loop_poles",
    "compliance",
    "compliance_figure",
    "load_step",
    "estimator_error_summary",
    "estimator_response",
    "LinearLoop",
    "Motors",
    "OperatingPoint",
    "TUNING_KEYS",
    "linear_loop",
    "loop_analysis",
    "linear_system",
    "loop_figures",
    "disk_margins_of",
    "loop_margins",
    "loop_margins_of",
    "loop_matrix",
    "loop_response",
    "operating_point",
    "pole_summary",
    "radial_step",
    "reference_step",
    "step_figure",
    "step_figures",
    "tracking_response",
    "tuning_guidance",
    "write_estimator_figure",
]

ESTIMATE_NAMES = ("raw", "filtered", "observed", "synthetic", "notch")


def _channel(system: DiscreteSystem, motor: int) -> tuple[np.ndarray, ...]:
    i = min(motor, system.channels - 1)
    return system.Ad[i], system.Bd[i], system.Cd[i], system.Dd[i]


JOINT_UNITS = {"revolute": ("rad", "N m"), "prismatic": ("m", "N")}  # position and effort, per kind


class OperatingPoint(NamedTuple):
    """Where the loop is linearized, at rest: the link-side motor positions ``theta`` (rad or m)."""

    theta: np.ndarray
    source: str  # "radius" (the radial arm at a radius and direction), "neutral", "theta" (given)
    radius: float | None  # m, the wafer's radius (the radial arm), else None
    direction: float | None  # rad
    description: str


def _values(theta: np.ndarray, units: tuple[str, ...]) -> str:
    return "[" + ", ".join(f"{v:.4g} {u}" for v, u in zip(theta, units, strict=True)) + "]"


def operating_point(
    model: Any, *, radius: float | None = None, direction: float | None = None, theta: Any = None
) -> OperatingPoint:
    """The configuration the analysis linearizes at on ``model`` (a RobotModel).

    ``theta`` (N values, rad or m) is used on any robot. Without it: the radial wafer arm at
    ``radius`` (m; default mid-stroke, 0.45 m) along ``direction`` (rad; default 0), a Z lift at
    its neutral height; any other robot at :meth:`RobotModel.neutral` (mid-range of each joint,
    where the drive's springs are set). A radius or direction on a robot without radial kinematics,
    or both a radius and a θ, is an InputError.
    """
    names = ", ".join(model.motor_names)
    if theta is not None:
        if radius is not None or direction is not None:
            raise InputError("theta: give either the configuration theta or a radius and direction, not both")
        values = np.asarray(theta, dtype=float).ravel()
        if values.shape != (model.nq,) or not np.all(np.isfinite(values)):
            raise InputError(f"theta: {np.asarray(theta).tolist()} is not allowed; the robot has {model.nq} "
                             f"motors ({names}): give {model.nq} finite values (rad or m)")  # fmt: skip
        lower, upper = model.joint_limits()[:2]
        q = model.T @ values
        outside = [
            f"{model.motor_names[i]} at {q[i]:.6g} outside [{lower[i]:.6g}, {upper[i]:.6g}] {model.units[i]}"
            for i in range(model.nq)
            if not lower[i] - LIMIT_MARGIN <= q[i] <= upper[i] + LIMIT_MARGIN
        ]
        if outside:
            where = "; ".join(outside)
            raise InputError(f"theta: {values.tolist()} is not allowed; it puts the joint {where}")
        r = d = None
        if model.is_radial_arm:
            r, d = (float(x) for x in model.arm.radial(values[list(model.arm_motors)]))
        return OperatingPoint(values, "theta", r, d, f"at rest at θ = {_values(values, model.units)} (given)")
    if not model.is_radial_arm:
        if radius is not None or direction is not None:
            which = "radius" if radius is not None else "direction"
            raise InputError(f"{which}: the robot ({names}) has no radial kinematics (the belt-driven wafer "
                             "arm's); give the configuration theta, or none for its neutral one")  # fmt: skip
        values = np.asarray(model.neutral(), dtype=float)
        text = ("at rest at the neutral configuration (mid-range of each joint, where the springs are set), "
                f"θ = {_values(values, model.units)}")  # fmt: skip
        return OperatingPoint(values, "neutral", None, None, text)
    r = MID_STROKE_RADIUS if radius is None else float(radius)
    d = 0.0 if direction is None else float(direction)
    values = np.asarray(model.inverse_kinematics(r, d), dtype=float)
    text = f"at rest at r = {r:g} m, direction {d:g} rad"
    if model.lift_motor is not None:
        text += f", {model.motor_names[model.lift_motor]} at {values[model.lift_motor]:g} m"
    return OperatingPoint(values, "radius", r, d, text)


def _where(radius: float | None, direction: float | None, theta: Any) -> dict[str, Any]:
    return {"radius": radius, "direction": direction, "theta": theta}


def estimator_response(
    scenario: dict[str, Any],
    freqs_hz: np.ndarray,
    *,
    radius: float | None = None,
    direction: float | None = None,
    theta: Any = None,
) -> dict[str, Any]:
    """Each estimate / true velocity (complex, per motor) on a rigid axis, exact model and model error.

    The encoder reads θ = V/(jω); the observer and disturbance observer get the previous tick's
    v = ρ·jωV (ρ = 1 exact; with model error ρ = (M̂⁻¹M)_ii, the controller's model against the truth,
    at the configuration of :func:`operating_point`: the wafer's ``radius`` (m) along ``direction``
    (rad) on the radial arm, else ``theta`` or the neutral configuration).
    """
    true_model = build_robot(scenario, controller=False)
    ctrl_model = build_robot(scenario, controller=True)
    theta0 = operating_point(true_model, radius=radius, direction=direction, theta=theta).theta
    rho = np.diag(np.linalg.solve(ctrl_model.mass_matrix(theta0), true_model.mass_matrix(theta0)))
    estimator = build_servo(scenario, ctrl_model).estimator
    omega = 2 * np.pi * np.asarray(freqs_hz)
    h = estimator.discrete.frequency_response(omega)  # (m, ny, 2, W)
    delay = np.exp(-1j * omega * estimator.dt)
    out: dict[str, Any] = {"frequency_hz": np.asarray(freqs_hz), "model_ratio": rho}
    for case, ratio in (("exact", np.ones_like(rho)), ("model_error", rho)):
        per_motor = []
        for i in range(len(rho)):
            hi = h[min(i, h.shape[0] - 1)]
            per_motor.append(hi[:, 0] / (1j * omega) + hi[:, 1] * ratio[i] * 1j * omega * delay)
        out[case] = {name: np.stack([pm[k] for pm in per_motor]) for k, name in enumerate(ESTIMATE_NAMES)
                     if k < h.shape[1]}  # fmt: skip
    return out


def _jacobian_of(f: Any, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """∂f/∂x by central differences (f: (n,) -> (m,))."""
    return np.column_stack([(f(x + e) - f(x - e)) / (2 * eps) for e in eps * np.eye(len(x))])


def _controller_stiffness(dynamics: Any, theta: np.ndarray, tau0: np.ndarray) -> np.ndarray:
    """∂τ/∂θ of the computed torque at rest, τ = M̂(θ) v₀ + ĝ(θ) with v₀ = M̂⁻¹(τ₀ − ĝ) the v that
    holds the equilibrium torque ``tau0`` (ĥ is quadratic in the velocity: no term at rest). Zero
    for a model without gravity."""
    gravity = getattr(dynamics, "gravity", None)
    n = len(theta)
    if gravity is None:
        return np.zeros((n, n))
    v0 = np.linalg.solve(dynamics.mass_matrix(theta), tau0 - gravity(theta))
    if not (np.any(v0) or np.any(gravity(theta))):
        return np.zeros((n, n))
    return _jacobian_of(lambda th: dynamics.mass_matrix(th) @ v0 + gravity(th), theta)


def _tool_jacobian(model: Any, theta: np.ndarray) -> np.ndarray:
    """d(tool x, y, z)/dθ, m/rad (m/m on a prismatic axis), shape (3, nq)."""
    import pinocchio as pin

    pm = model.pin_model
    frame = pm.getFrameId(model.spec.tool_frame)
    jq = pin.computeFrameJacobian(pm, pm.createData(), model.T @ theta, frame, pin.LOCAL_WORLD_ALIGNED)
    return jq[:3] @ model.T


def _linearized(scenario: dict[str, Any], where: dict[str, Any]) -> dict[str, Any]:
    """The plant linearized at rest at the :func:`operating_point` of ``where`` (viscous friction
    only; at its gravity equilibrium) and the servo."""
    plant = build_plant(scenario)
    viscous = plant.params.friction.viscous if plant.params.friction is not None else np.zeros(plant.n)
    linear = dataclasses.replace(
        plant, params=dataclasses.replace(plant.params, friction=Friction(0 * viscous, viscous),
                                          ripple=None, load=None, torque_limit=None),
    )  # fmt: skip
    n = plant.n
    point = operating_point(plant.model, **where)
    theta0 = point.theta
    # at the gravity equilibrium; A = ∂rhs/∂y and B = ∂rhs/∂τ (with a current-loop lag the command
    # enters through the lag state) from the generated Jacobians; no Coulomb friction to linearize
    plant_lin = linearize(linear, theta0, coulomb="zero")  # the generated Jacobians
    y0, tau0 = plant_lin.y0, plant_lin.tau0
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    if servo.estimator.feedback != "notch":  # its unused poles would pollute the list
        servo = dataclasses.replace(servo, estimator=dataclasses.replace(servo.estimator, notch=None))
    theta_encoder = np.array(linear.rotor_angle(y0))
    stiffness = _controller_stiffness(servo.motion.dynamics, theta_encoder, tau0)
    return {"plant": plant, "linear": linear, "theta0": theta0, "y0": y0, "tau0": tau0, "point": point,
            "a": plant_lin.a, "b": plant_lin.b, "servo": servo, "n": n,
            "theta_encoder": theta_encoder, "controller_stiffness": stiffness}  # fmt: skip


class LinearLoop(NamedTuple):
    """The loop linearized at rest, cut at the torque commands (see :func:`_loop`):
    X⁺ = A X + B w + L τ_load + R θr, commands τ = C X, closed by w = τ."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    load: np.ndarray  # (X, n): a link-side load torque held over the period, per motor
    reference: np.ndarray  # (X, n): a motor-angle reference (rad) held over the period, no feedforward
    link: np.ndarray  # indices of the link-side angles in X
    jacobian: np.ndarray  # (2, n) m/rad: the wafer's (x, y) per motor angle; (3, n): the tool's (x, y, z)
    dt: float
    v_input: np.ndarray  # (X, n): an acceleration (rad/s²) added to v, held over the period
    kp: np.ndarray  # (n,) 1/s²: the PD gains of the loop
    kd: np.ndarray  # (n,) 1/s
    feedforward: np.ndarray  # (n, n) s²: the compliance feedforward C of the rotor reference
    point: str = "wafer"  # what ``jacobian`` moves: "wafer" (the radial arm) or "tool" (any robot)
    # controller.filter.on_reference on a filtered-feedback loop: the low-pass F the D term's θ̇r
    # passes through (its discrete system); None: θ̇r enters unfiltered
    reference_filter: DiscreteSystem | None = None

    @property
    def closed(self) -> np.ndarray:
        """The closed-loop state matrix A + B C."""
        return self.a + self.b @ self.c


def linear_system(
    scenario: dict[str, Any],
    *,
    radius: float | None = None,
    direction: float | None = None,
    theta: Any = None,
) -> LinearLoop:
    """The scenario's :class:`LinearLoop` at rest at the :func:`operating_point`: on the radial arm
    the wafer at ``radius`` (m; default mid-stroke) along ``direction`` (rad), else ``theta`` (N
    values, rad or m) or the robot's neutral configuration."""
    lin = _linearized(scenario, _where(radius, direction, theta))
    n, servo, linear, y0, tau0 = lin["n"], lin["servo"], lin["linear"], lin["y0"], lin["tau0"]
    zero = np.zeros(n)

    def rhs_with_load(torque: np.ndarray) -> np.ndarray:
        loaded = dataclasses.replace(
            linear, params=dataclasses.replace(linear.params, load=LoadDisturbance(torque, 0.0, zero, 0.0))
        )
        return loaded.rhs(0.0, y0, tau0)

    b_load = np.column_stack([(rhs_with_load(e) - rhs_with_load(-e)) / 2 for e in np.eye(n)])
    c = np.zeros((n, len(y0)))
    c[:, :n] = np.eye(n)

    def zoh(inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi, gamma, *_ = signal.cont2discrete((lin["a"], inputs, c, np.zeros((n, n))), servo.dt, method="zoh")
        return phi, gamma

    phi, gamma = zoh(lin["b"])
    delay = scenario["controller"]["delay_samples"]
    a, b, cmd, v_input = _loop(phi, gamma, servo, lin["theta_encoder"], n, delay, lin["controller_stiffness"])
    load = np.zeros((len(a), n))
    load[: len(y0)] = zoh(b_load)[1]
    link = np.asarray(linear.link_angle(np.arange(len(y0))))
    gains = servo.motion.gains
    kp, kd = np.broadcast_to(gains.kp, (n,)), np.broadcast_to(gains.kd, (n,))
    reference = v_input * kp[None, :]  # a reference θr adds Kp θr to v
    ff = build_feedforward(scenario, servo.motion.dynamics).compliance
    model = lin["plant"].model
    if model.is_radial_arm:
        jacobian, point = model.jacobian(lin["theta0"]), "wafer"
    else:
        jacobian, point = _tool_jacobian(model, lin["theta0"]), "tool"
    velocity_filter = servo.estimator.lowpass.discrete if filters_reference(scenario["controller"]) else None
    return LinearLoop(a, b, cmd, load, reference, link, jacobian, servo.dt, v_input, kp, kd, ff, point,
                      velocity_filter)  # fmt: skip


def linear_loop(scenario: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The scenario's loop linearized at rest at mid-stroke and cut at the torque commands.

    Returns (A, B, C, dt): X⁺ = A X + B w, τ = C X, closed by w = τ (see :func:`_loop`).
    """
    loop = linear_system(scenario)
    return loop.a, loop.b, loop.c, loop.dt


def compliance(scenario: dict[str, Any] | LinearLoop, freqs_hz: np.ndarray) -> dict[str, np.ndarray]:
    """Closed-loop compliance: a load torque on the link side (held over each servo period) to the
    link-side angle, rad/(N m) (m/N on a prismatic axis), ``link`` (F, n, n) [frequency, angle,
    load], and to the wafer position, m/(N m), ``wafer`` (F, n) [frequency, load] (the wafer
    Jacobian at the configuration); on a robot other than the radial arm the tool frame's (x, y, z)
    position instead, under ``tool``."""
    loop = scenario if isinstance(scenario, LinearLoop) else linear_system(scenario)
    closed = loop.closed
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, dtype=float) * loop.dt)
    eye = np.eye(len(closed))
    loads = np.broadcast_to(loop.load, (len(z), *loop.load.shape))
    h = np.linalg.solve(z[:, None, None] * eye - closed, loads)
    link_response = h[:, loop.link, :]
    moved = np.linalg.norm(np.einsum("wk,fkl->fwl", loop.jacobian, link_response), axis=1)
    return {"link": link_response, loop.point: moved}


def closed_loop_poles(scenario: dict[str, Any], **where: Any) -> np.ndarray:
    """Discrete closed-loop poles (z) of the scenario's loop linearized at rest (at mid-stroke on the
    radial arm, else the neutral configuration; ``where``: :func:`linear_system`'s radius,
    direction or theta)."""
    return scipy.linalg.eigvals(linear_system(scenario, **where).closed)


def loop_response(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float, motor: int, freqs_hz: np.ndarray
) -> np.ndarray:
    """The loop transfer L(e^{jωT}) broken at ``motor``'s torque command, the other loops closed
    (negative-feedback convention: the loop is closed by 1 + L = 0), at ``freqs_hz`` (Hz)."""
    others = [i for i in range(b.shape[1]) if i != motor]
    closed = a + b[:, others] @ c[others]
    eye = np.eye(len(closed))
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, dtype=float) * dt)
    out = np.empty(len(z), dtype=complex)
    for start in range(0, len(z), 256):  # batched solves, a bounded stack of matrices
        zz = z[start : start + 256, None, None]
        rhs = np.broadcast_to(b[:, motor], (len(zz), len(closed)))[..., None]
        x = np.linalg.solve(zz * eye - closed, rhs)
        out[start : start + len(zz)] = -(x[..., 0] @ c[motor])
    return out


def loop_margins(response: np.ndarray, freqs_hz: np.ndarray) -> dict[str, float | None]:
    """Classical margins of a sampled loop response L (python-control's method for
    frequency-response data, every crossing: :func:`ddrobot.margins.frd_margins`) and the peaks of
    S = 1/(1 + L) and T = L/(1 + L).

    A loop conditionally stable through its flexible modes crosses −180° more than once: the gain
    margin ``gain_db`` is the smallest gain increase that reaches −1 (dB > 0, at
    ``phase_crossover_hz``) and ``gain_reduction_db`` the smallest decrease that does (dB < 0, at
    ``lower_phase_crossover_hz``). ``phase_deg`` is the smallest phase margin over the gain
    crossovers, at ``gain_crossover_hz``; the delay margin ``delay_ms`` is that phase margin over
    its frequency. Units: dB, degrees, ms, Hz. None where the response has no such crossover.
    """
    gm, pm, sm, wpc, wgc, _ = frd_margins(response, 2 * np.pi * np.asarray(freqs_hz, dtype=float))

    def hz(w: float) -> float | None:
        return float(w) / (2 * np.pi) if np.isfinite(w) and w > 0 else None

    def db(g: float | None) -> float | None:
        return None if g is None else float(20 * np.log10(g))

    up = [(g, w) for g, w in zip(gm, wpc, strict=True) if np.isfinite(g) and g > 1]
    down = [(g, w) for g, w in zip(gm, wpc, strict=True) if np.isfinite(g) and 0 < g < 1]
    gain_up, w_up = min(up) if up else (None, np.nan)
    gain_down, w_down = max(down) if down else (None, np.nan)
    finite = [(p, w) for p, w in zip(pm, wgc, strict=True) if np.isfinite(p) and np.isfinite(w) and w > 0]
    phase, w_gc = min(finite) if finite else (None, np.nan)
    sensitivity, complementary = np.abs(1 / (1 + response)), np.abs(response / (1 + response))
    return {
        "gain_db": db(gain_up),
        "gain_reduction_db": db(gain_down),
        "phase_deg": None if phase is None else float(phase),
        "delay_ms": None if phase is None else 1e3 * float(np.radians(phase) / w_gc),
        "gain_crossover_hz": hz(w_gc),
        "phase_crossover_hz": hz(w_up),
        "lower_phase_crossover_hz": hz(w_down),
        "stability_margin": float(sm.min()) if len(sm) and np.isfinite(sm).any() else None,
        "sensitivity_peak_db": float(20 * np.log10(sensitivity.max())),
        "sensitivity_peak_hz": float(freqs_hz[int(np.argmax(sensitivity))]),
        "complementary_peak_db": float(20 * np.log10(complementary.max())),
    }


def loop_margins_of(
    loop: LinearLoop, freqs_hz: np.ndarray, refine: int = 401
) -> tuple[list[np.ndarray], dict[str, list[Any]]]:
    """L broken at each motor's torque (the others closed) on ``freqs_hz``, and its
    :func:`loop_margins`, each a list [motor 1, ..., motor N]. The peaks of S and T are refined on a
    dense grid of ``refine`` points around the sampled maximum, so a sharp resonance is not
    under-read."""
    responses, per_motor = [], []
    for m in range(loop.b.shape[1]):
        h = loop_response(loop.a, loop.b, loop.c, loop.dt, m, freqs_hz)
        margins = loop_margins(h, freqs_hz)
        peaks = (("sensitivity_peak", lambda x: 1 / (1 + x)), ("complementary_peak", lambda x: x / (1 + x)))
        for key, peak_of in peaks:
            k = int(np.argmax(np.abs(peak_of(h))))
            near = np.linspace(freqs_hz[max(k - 1, 0)], freqs_hz[min(k + 1, len(freqs_hz) - 1)], refine)
            local = np.abs(peak_of(loop_response(loop.a, loop.b, loop.c, loop.dt, m, near)))
            margins[f"{key}_db"] = max(margins[f"{key}_db"], float(20 * np.log10(local.max())))
            if key == "sensitivity_peak":
                margins["sensitivity_peak_hz"] = float(near[int(np.argmax(local))])
        responses.append(h)
        per_motor.append(margins)
    return responses, {key: [m[key] for m in per_motor] for key in per_motor[0]}


def loop_matrix(loop: LinearLoop, freqs_hz: np.ndarray) -> np.ndarray:
    """The multiloop transfer L(e^{jωT}) = −C (zI − A)⁻¹ B, broken at every motor's torque command
    at once (negative-feedback convention: the loop is closed by det(I + L) = 0), shape (F, n, n)
    [frequency, command, input], at ``freqs_hz`` (Hz). Its diagonal entry i with the other loops
    closed is :func:`loop_response` of motor i."""
    eye = np.eye(len(loop.a))
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, dtype=float) * loop.dt)
    out = np.empty((len(z), loop.b.shape[1], loop.b.shape[1]), dtype=complex)
    for start in range(0, len(z), 256):  # batched solves, a bounded stack of matrices
        zz = z[start : start + 256, None, None]
        x = np.linalg.solve(zz * eye - loop.a, np.broadcast_to(loop.b, (len(zz), *loop.b.shape)))
        out[start : start + len(zz)] = -(loop.c @ x)
    return out


def disk_margins_of(
    loop: LinearLoop, freqs_hz: np.ndarray, responses: list[np.ndarray] | None = None, refine: int = 401
) -> dict[str, Any]:
    """Balanced (skew σ = 0) disk margins of the loop cut at the torque commands
    (:mod:`ddrobot.disk`): ``loop_at_a_time``, a list per motor (that loop perturbed, the others
    closed and nominal: α = 1 / max_ω |S_i − 1/2|, S_i = 1 / (1 + L_i) of :func:`loop_response`,
    or of ``responses`` if given), and ``multiloop`` (every loop perturbed at once, independently:
    α = 1 / max_ω μ̄(S − I/2), S = (I + L)⁻¹ of :func:`loop_matrix`, μ̄ the D-scaled upper bound,
    so α is conservative for more than three motors), each minimum refined on ``refine`` points
    between the neighbours of its worst sample (0: none). Each is :func:`ddrobot.disk.disk_figures`:
    ``alpha``, gain factors ``gain_lower``/``gain_upper`` and in dB, ``phase_deg``, ``at_hz``.
    ``stable`` is False (and every margin zero) for a linearly unstable closed loop."""
    freqs = np.asarray(freqs_hz, dtype=float)
    n = loop.b.shape[1]
    stable = bool(np.abs(scipy.linalg.eigvals(loop.closed)).max() < 1.0)
    if not stable:
        none = disk_figures(0.0)
        return {"skew": 0.0, "stable": False, "loop_at_a_time": [dict(none) for _ in range(n)],
                "multiloop": none}  # fmt: skip
    if responses is None:
        responses = [loop_response(loop.a, loop.b, loop.c, loop.dt, m, freqs) for m in range(n)]

    def near(at_hz: float) -> np.ndarray:  # a dense grid between the neighbours of the worst sample
        k = int(np.argmin(np.abs(freqs - at_hz)))
        return np.linspace(freqs[max(k - 1, 0)], freqs[min(k + 1, len(freqs) - 1)], refine)

    each = []
    for m, h in enumerate(responses):
        alpha, at = disk_margin_siso(h, freqs)
        if refine:
            dense = near(at)
            h_dense = loop_response(loop.a, loop.b, loop.c, loop.dt, m, dense)
            alpha, at = min((alpha, at), disk_margin_siso(h_dense, dense))
        each.append(disk_figures(alpha, at))

    def multiloop(grid: np.ndarray) -> tuple[float, float]:
        return disk_margin_multiloop(np.linalg.inv(np.eye(n)[None] + loop_matrix(loop, grid)), grid)

    alpha, at = multiloop(freqs)
    if refine:
        alpha, at = min((alpha, at), multiloop(near(at)))
    return {"skew": 0.0, "stable": True, "loop_at_a_time": each, "multiloop": disk_figures(alpha, at)}


def _num(value: float | None, spec: str) -> str:
    return "none" if value is None else format(value, spec)


def _save(fig: Any, path: Path) -> None:
    """Grid every axis, lay out and write the figure atomically as PNG, then free it."""
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


class Motors(NamedTuple):
    """The motors as the figures label them."""

    names: tuple[str, ...]
    units: tuple[str, ...]  # position: "rad" or "m"
    efforts: tuple[str, ...]  # "N m" or "N"
    shown: int = 0  # the motor the one-motor figures show (0-based): the radial arm's first arm motor

    @classmethod
    def of(cls, model: Any) -> Motors:
        """The motors of a RobotModel."""
        shown = model.arm_motors[0] if model.is_radial_arm else 0
        units = tuple(JOINT_UNITS[k][0] for k in model.joint_kinds)
        efforts = tuple(JOINT_UNITS[k][1] for k in model.joint_kinds)
        return cls(tuple(model.motor_names), units, efforts, shown)

    @classmethod
    def default(cls, n: int) -> Motors:
        """n revolute motors without names (the figures' default)."""
        return cls(("",) * n, ("rad",) * n, ("N m",) * n, 0)

    def label(self, i: int) -> str:
        return f"motor {i + 1}" + (f" ({self.names[i]})" if self.names[i] else "")

    def per(self, i: int) -> str:
        """The unit of a compliance on motor i: rad/(N m) or m/N."""
        effort = self.efforts[i]
        return f"{self.units[i]}/({effort})" if " " in effort else f"{self.units[i]}/{effort}"


def _grid(n: int, columns: int = 3) -> tuple[int, int]:
    cols = min(n, columns)
    return -(-n // cols), cols


def _positive(values: np.ndarray) -> np.ndarray:
    """NaN where a magnitude is not > 0 (a log axis cannot show it)."""
    values = np.asarray(values, dtype=float)
    return np.where(values > 0, values, np.nan)


def loop_figures(
    responses: dict[str, list[np.ndarray]],
    freqs_hz: np.ndarray,
    folder: Path,
    margins: dict[str, dict[str, list[Any]]] | None = None,
    motors: Motors | None = None,
    disks: dict[str, dict[str, Any]] | None = None,
) -> None:
    """loop.png (Bode of L at ``motors.shown``, motor 1 by default, gain crossovers marked; with
    ``margins`` from :func:`loop_margins` per variant, the phase and gain margins in the legend and
    a table of them for every motor) and sensitivity.png (|S|, |T| at every motor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(next(iter(responses.values())))
    motors = Motors.default(n) if motors is None else motors
    k_m = motors.shown
    rows = len(responses) + 1
    width = max(8.0, 2.0 + 1.25 * n) if not disks else max(11.0, 2.0 + 2.6 * (n + 1))
    fig = plt.figure(figsize=(width, 6.5 + (0.3 * rows + 0.4 if margins else 0.0)))
    heights = [3.0, 3.0] + ([0.3 * rows + 0.4] if margins else [])
    grid = fig.add_gridspec(len(heights), 1, height_ratios=heights)
    mag = fig.add_subplot(grid[0])
    phase = fig.add_subplot(grid[1], sharex=mag)
    for name, per_motor in responses.items():
        h = per_motor[k_m]
        label = name
        if margins is not None:
            m = margins[name]
            label += f" (PM {_num(m['phase_deg'][k_m], '.0f')}°, GM {_num(m['gain_db'][k_m], '.1f')} dB)"
        line = mag.semilogx(freqs_hz, 20 * np.log10(np.abs(h)), label=label)[0]
        deg = np.degrees(np.unwrap(np.angle(h)))
        crossing = np.nonzero(np.diff(np.sign(np.abs(h) - 1)))[0]
        if len(crossing):  # the phase at the first gain crossover in (-360, 0]: margins read off -180
            k = int(crossing[0])
            deg -= 360.0 * np.ceil(deg[k] / 360.0)
            mag.plot(freqs_hz[k], 0.0, "o", color=line.get_color(), ms=4)
            phase.plot(freqs_hz[k], deg[k], "o", color=line.get_color(), ms=4)
        phase.semilogx(freqs_hz, deg, color=line.get_color())
    mag.axhline(0, color="k", lw=0.8)
    phase.axhline(-180, color="k", lw=0.8, ls="--")
    mag.set_ylabel("|L| [dB]")
    phase.set_ylabel("phase of L [deg]")
    phase.set_xlabel("frequency [Hz]")
    others = "the other motor closed" if n == 2 else "the other motors closed"
    title = f"Loop transfer broken at {motors.label(k_m)}'s torque input ({others}); dots: gain crossover"
    mag.set_title(title if len(title) < 95 else title.replace("; dots", ";\ndots"), fontsize=10)
    mag.legend(fontsize=8)
    if margins is not None:
        table = fig.add_subplot(grid[2])
        table.axis("off")

        def disk(d: dict[str, Any]) -> str:
            return f"disk ±{_num(d['phase_deg'], '.0f')}°, ±{_num(d['gain_upper_db'], '.1f')} dB"

        cells = [[f"{_num(m['phase_deg'][i], '.0f')}° / {_num(m['gain_db'][i], '.1f')} dB"
                  + (f"; {disk(disks[name]['loop_at_a_time'][i])}" if disks else "") for i in range(n)]
                 + ([disk(disks[name]["multiloop"])] if disks else [])
                 for name, m in margins.items()]  # fmt: skip
        heads = [f"motor {i + 1}" for i in range(n)] + (["all loops at once"] if disks else [])
        drawn = table.table(cellText=cells, rowLabels=list(margins), colLabels=heads, cellLoc="center",
                            bbox=[0.0, 0.0, 1.0, 1.0])  # fmt: skip
        drawn.auto_set_font_size(False)
        drawn.set_fontsize(7)
        title = "phase margin / gain margin (up) per motor, loop broken at that motor"
        if disks:
            title += "; balanced disk margins (phase, gain), that loop / every loop perturbed"
        table.set_title(title, fontsize=8)
    _save(fig, folder / "loop.png")
    shown = [name for name in ("model-correction", "conventional") if name in responses]
    rows_s, cols = _grid(n)
    fig, axes = plt.subplots(rows_s, cols, figsize=(max(8.0, 4.0 * cols), 0.7 + 3.3 * rows_s), squeeze=False,
                             sharex=True)  # fmt: skip
    for i in range(rows_s * cols):
        ax = axes.flat[i]
        if i >= n:
            ax.axis("off")
            continue
        for name in shown:
            h = responses[name][i]
            line = ax.semilogx(freqs_hz, 20 * np.log10(np.abs(1 / (1 + h))), label=f"S, {name}")[0]
            ax.semilogx(freqs_hz, 20 * np.log10(np.abs(h / (1 + h))), ls="--", color=line.get_color(),
                        label=f"T, {name}")  # fmt: skip
        ax.axhline(6, color="k", lw=0.8, ls=":")
        ax.set_title(f"{motors.label(i)}", fontsize=9)
        if i % cols == 0:
            ax.set_ylabel("[dB]")
        if i >= n - cols:
            ax.set_xlabel("frequency [Hz]")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Sensitivity S and complementary sensitivity T, loop broken at each motor", fontsize=10)
    _save(fig, folder / "sensitivity.png")


def _unstable(loop: LinearLoop) -> bool:
    return bool(np.abs(scipy.linalg.eigvals(loop.closed)).max() > 1.0)


def _response(loop: LinearLoop, inputs: np.ndarray, ticks: int, first: int) -> np.ndarray:
    """Link-side angles (ticks, n) of the closed loop from rest, an input held from tick ``first``
    on (X⁺ = (A + B C) X + ``inputs``)."""
    closed = loop.closed
    x = np.zeros(len(closed))
    link = np.empty((ticks, len(loop.link)))
    for k in range(ticks):
        link[k] = x[loop.link]
        x = closed @ x + (inputs if k >= first else 0.0)
    return link


def _settling(t: np.ndarray, signal_: np.ndarray, final: float, band: float) -> float | None:
    """s: the time after which ``signal_`` stays within ``band`` of ``final``; None if it never does."""
    outside = np.nonzero(np.abs(signal_ - final) > band)[0]
    if not len(outside):
        return float(t[0])
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else None


def load_step(
    scenario: dict[str, Any] | LinearLoop, motor: int = 0, duration_s: float = 0.5
) -> dict[str, Any]:
    """Response of the linearized closed loop to a 1 N m load-torque step on ``motor``'s link side
    at t = 0 (held from the first servo period on), at rest.

    Returns ``t`` (s), the link-angle deviation ``link`` (N, n) rad/(N m), the wafer deviation
    ``wafer`` (N,) m/(N m), and ``peak_wafer_m_per_nm``, ``peak_time_ms``, ``settling_time_ms``
    (after which the wafer deviation stays within 5 % of its peak around its final value); for a
    linearly unstable loop ``unstable`` is True and the figures are None. On a robot other than the
    radial arm the tool's position: ``tool`` and ``peak_tool_m_per_nm`` (1 N on a prismatic axis).
    """
    loop = scenario if isinstance(scenario, LinearLoop) else linear_system(scenario)
    n, p = loop.load.shape[1], loop.point
    ticks = int(round(duration_s / loop.dt)) + 1
    t = np.arange(ticks) * loop.dt
    if _unstable(loop):  # no steady response to speak of
        nothing = np.full((ticks, n), np.nan)
        return {"t": t, "link": nothing, p: nothing[:, 0], "unstable": True,
                f"peak_{p}_m_per_nm": None, "peak_time_ms": None, "settling_time_ms": None}  # fmt: skip
    link = _response(loop, loop.load[:, motor], ticks, first=0)
    moved = np.linalg.norm(link @ loop.jacobian.T, axis=1)
    peak = int(np.argmax(moved))
    settle = _settling(t, moved, moved[-1], 0.05 * moved[peak])
    return {
        "t": t, "link": link, p: moved, "unstable": False,
        f"peak_{p}_m_per_nm": float(moved[peak]), "peak_time_ms": 1e3 * float(t[peak]),
        "settling_time_ms": None if settle is None else 1e3 * float(settle),
    }  # fmt: skip


def step_figures(response: np.ndarray, t: np.ndarray) -> dict[str, float | None]:
    """Overshoot (% of the final value), 10–90 % rise time and 2 % settling time (ms) of a step
    response ``response`` (N,) at times ``t`` (s) that starts at 0 and ends near its final value."""
    final = float(response[-1])
    if not np.isfinite(final) or abs(final) < 1e-300:
        return {"final": None, "overshoot_pct": None, "rise_time_ms": None, "settling_time_ms": None}
    unit = response / final
    above10, above90 = np.nonzero(unit >= 0.1)[0], np.nonzero(unit >= 0.9)[0]
    rise = 1e3 * float(t[above90[0]] - t[above10[0]]) if len(above90) and len(above10) else None
    settle = _settling(t, unit, 1.0, 0.02)
    return {
        "final": final,
        "overshoot_pct": max(0.0, 100.0 * float(unit.max() - 1.0)),
        "rise_time_ms": rise,
        "settling_time_ms": None if settle is None else 1e3 * settle,
    }


def reference_step(
    scenario: dict[str, Any] | LinearLoop, delta_theta: np.ndarray, duration_s: float = 0.5
) -> dict[str, Any]:
    """Response of the linearized closed loop to a step ``delta_theta`` (n,) rad of the motor-angle
    reference at rest, without feedforward (the reference changes just after t = 0: the servo sees
    it from the second period on, as the simulation of a ``trajectory.kind = "step"`` does).

    Returns ``t`` (s), the link-side angles ``link`` (N, n) rad and the wafer displacement ``wafer``
    (N, 2) m (the Jacobian at the configuration; the tool's (N, 3), ``tool``, on a robot other than
    the radial arm); ``unstable`` is True (and the responses NaN) for a linearly unstable loop.
    """
    loop = scenario if isinstance(scenario, LinearLoop) else linear_system(scenario)
    ticks = int(round(duration_s / loop.dt)) + 1
    t = np.arange(ticks) * loop.dt
    if _unstable(loop):
        nothing = np.full((ticks, len(loop.link)), np.nan)
        return {"t": t, "link": nothing, loop.point: np.full((ticks, len(loop.jacobian)), np.nan),
                "unstable": True}  # fmt: skip
    link = _response(loop, loop.reference @ np.asarray(delta_theta, dtype=float), ticks, first=1)
    return {"t": t, "link": link, loop.point: link @ loop.jacobian.T, "unstable": False}


def tracking_response(
    loop: LinearLoop, freqs_hz: np.ndarray, *, compliance: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Link-side tracking error of a sinusoidal motor reference θr (rad) with the loop's feedforward.

    The reference path as the servo runs it: computed torque with the acceleration and velocity
    feedforward of θr and the compliance feedforward θr,rotor = θr + C θ̈r (``compliance``, s²;
    default the loop's own ``feedforward``), so v gets (Kp + jω Kd − ω²)(I − ω² C) θr, with Kd
    times F(e^{jωT}) where the loop filters its reference velocity (``reference_filter``). Returns
    ``link`` (F, n, n) complex, the link-side error θr − θlink per unit reference [frequency,
    error motor, reference motor], and ``wafer`` (F, n) m/rad, the wafer error's magnitude per unit
    reference on each motor (the Jacobian at the configuration; ``tool``, the tool's, on a robot
    other than the radial arm). NaN for an unstable loop.
    """
    freqs = np.asarray(freqs_hz, dtype=float)
    n = len(loop.link)
    if _unstable(loop):
        return {"link": np.full((len(freqs), n, n), np.nan + 0j),
                loop.point: np.full((len(freqs), n), np.nan)}  # fmt: skip
    c = loop.feedforward if compliance is None else np.asarray(compliance, dtype=float)
    w = 2 * np.pi * freqs
    z = np.exp(1j * w * loop.dt)
    eye_x, eye_n = np.eye(len(loop.a)), np.eye(n)
    kd = np.broadcast_to(loop.kd[None, :], (len(w), n)).astype(complex)
    if loop.reference_filter is not None:  # the D term's θ̇r through F (controller.filter.on_reference)
        kd = kd * np.broadcast_to(loop.reference_filter.frequency_response(w)[:, 0, 0, :].T, (len(w), n))
    law = loop.kp[None, :] + 1j * w[:, None] * kd - (w**2)[:, None]  # (F, n)
    shift = eye_n[None] - (w**2)[:, None, None] * c[None]  # (F, n, n): I − ω² C
    drive = np.einsum("xn,fn,fnm->fxm", loop.v_input, law, shift)
    x = np.linalg.solve(z[:, None, None] * eye_x - loop.closed, drive)
    error = eye_n[None] - x[:, loop.link, :]
    moved = np.linalg.norm(np.einsum("wk,fkm->fwm", loop.jacobian, error), axis=1)
    return {"link": error, loop.point: moved}


def radial_step(loop: LinearLoop, radial_unit: np.ndarray, duration_s: float = 0.5) -> dict[str, Any]:
    """A 1 m step of the wafer's radial reference along ``radial_unit`` (2,), linearized: the motor
    reference step J⁻¹·radial_unit (the least-norm one with a Z lift: the lift does not move the
    wafer's x, y and stays), and the wafer's radial displacement per metre ``radial`` (N,). The
    radial arm's only."""
    if loop.point != "wafer":
        raise InputError("radial step: the radial wafer arm's only; this robot's loop moves its tool frame")
    jac = loop.jacobian
    square = jac.shape[0] == jac.shape[1]
    delta = np.linalg.solve(jac, radial_unit) if square else np.linalg.lstsq(jac, radial_unit, rcond=None)[0]
    step = reference_step(loop, delta, duration_s)
    return {**step, "radial": step["wafer"] @ radial_unit}


def compliance_figure(
    compliances: dict[str, dict[str, np.ndarray]],
    freqs_hz: np.ndarray,
    path: Path,
    motors: Motors | None = None,
    where: str = "closed loop, mid-stroke",
) -> None:
    """compliance.png: for a load on each motor's link side, its link-side compliance (top) and the
    wafer's (the tool's, on a robot other than the radial arm) (bottom), every variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(compliances.values()))
    n = first["link"].shape[1]
    point = "wafer" if "wafer" in first else "tool"
    motors = Motors.default(n) if motors is None else motors
    fig, axes = plt.subplots(2, n, figsize=(max(8.0, 2.9 * n), 6.5), sharex=True, squeeze=False)
    largest = max(float(np.nanmax(comp[point], initial=0.0)) for comp in compliances.values())
    for name, comp in compliances.items():
        for i in range(n):
            line = axes[0, i].loglog(freqs_hz, _positive(np.abs(comp["link"][:, i, i])), label=name)[0]
            moved = np.where(comp[point][:, i] > 1e-9 * largest, comp[point][:, i], np.nan)  # not rounding
            axes[1, i].loglog(freqs_hz, 1e6 * moved, color=line.get_color())
    for i in range(n):
        if not any(np.nanmax(c[point][:, i], initial=0.0) > 1e-9 * largest for c in compliances.values()):
            still = "the wafer's x, y do not move" if point == "wafer" else "the tool does not move"
            ax = axes[1, i]
            ax.text(0.5, 0.5, still, ha="center", va="center", transform=ax.transAxes, fontsize=8)
        axes[0, i].set_title(motors.label(i), fontsize=9)
        axes[0, i].set_ylabel(f"link / load [{motors.per(i)}]", fontsize=8)
        axes[1, i].set_ylabel(f"{point} / load [µm/{motors.efforts[i].replace('N m', '(N m)')}]", fontsize=8)
        axes[1, i].set_xlabel("frequency [Hz]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Compliance: load on each motor's link side ({where})", fontsize=10)
    _save(fig, path)


TRACKING_HZ = (1.0, 2.0, 5.0)  # where analysis.json reports the tracking error
TRACKING_BAND_HZ = 50.0  # tracking.png's upper frequency


def tracking_figure(
    tracking: dict[str, dict[str, dict[str, np.ndarray]]],
    freqs_hz: np.ndarray,
    path: Path,
    motors: Motors | None = None,
) -> None:
    """tracking.png: the link-side tracking error per unit reference on one motor (``motors.shown``,
    motor 1 by default), every variant, with the compliance feedforward (solid) and without it
    (dashed), and the wafer's (the tool's) error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (link, wafer) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    band = freqs_hz <= TRACKING_BAND_HZ  # a reference's band: beyond it C θ̈r amplifies as ω²
    freqs_hz = freqs_hz[band]
    first = next(iter(tracking.values()))["with"]
    point = "wafer" if "wafer" in first else "tool"
    motors = Motors.default(first["link"].shape[1]) if motors is None else motors
    k, unit = motors.shown, motors.units[motors.shown]
    tracking = {name: {c: {"link": v["link"][band], point: v[point][band]} for c, v in cases.items()}
                for name, cases in tracking.items()}  # fmt: skip
    for name, cases in tracking.items():
        line = link.loglog(freqs_hz, _positive(np.abs(cases["with"]["link"][:, k, k])), label=name)[0]
        colour = line.get_color()
        link.loglog(freqs_hz, _positive(np.abs(cases["without"]["link"][:, k, k])), color=colour, ls="--")
        wafer.loglog(freqs_hz, _positive(1e3 * cases["with"][point][:, k]), color=colour)
        wafer.loglog(freqs_hz, _positive(1e3 * cases["without"][point][:, k]), color=colour, ls="--")
    link.set_ylabel(f"link error / reference [{unit}/{unit}]")
    wafer.set_ylabel(f"{point} error / reference [mm/{unit}]")
    wafer.set_xlabel("frequency [Hz]")
    link.set_title(f"Tracking: sinusoidal reference on {motors.label(k)} (solid: with the scenario's "
                   "compliance feedforward, dashed: without)", fontsize=9)  # fmt: skip
    link.legend(fontsize=8)
    _save(fig, path)


def _diagonal_magnitude(h: np.ndarray) -> list[list[float]]:
    """|H[f, i, i]| per frequency, then motor."""
    return np.abs(np.diagonal(h, axis1=1, axis2=2)).tolist()


def _loop(
    phi: np.ndarray,
    gamma: np.ndarray,
    servo: Any,
    theta0: np.ndarray,
    n: int,
    delay: int,
    stiffness: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The servo's linear discrete law around the plant (Φ, Γ, rotor angles first), cut at the
    torque commands: X⁺ = A X + B w with w the torque entering the delay line (the plant without
    delay), and the controller's commands τ = C X. The closed loop is A + B C. An acceleration u
    added to v adds (B M̂ + E_v) u to X⁺, with E_v the rows of v_prev: returned as the fourth
    matrix (a motor-angle reference θr without feedforward is u = Kp θr). ``theta0`` is the
    encoder's reading at rest; ``stiffness`` (n, n), the computed torque's ∂τ/∂θ there (gravity:
    :func:`_controller_stiffness`), adds its term of the encoder angle to τ."""
    est, motion = servo.estimator, servo.motion
    select = FEEDBACK_VARIANTS.index(est.feedback)
    blocks = [_channel(est.discrete, i) for i in range(n)]
    dob = [_channel(motion.dob.discrete, i) for i in range(n)] if motion.dob is not None else []
    npl, ne = phi.shape[0], sum(blk[0].shape[0] for blk in blocks)
    nd = sum(blk[0].shape[0] for blk in dob)
    # state X = [plant, estimators, DOBs, v_prev, torque delay line, v delay line]; the estimators
    # and the DOB get the v of the torque that acted over the last period (ServoController)
    aligned = servo.delay_samples  # the estimators get the v of tick k − 1 − aligned
    sizes = [npl, ne, nd, n, n * delay, n * aligned]
    offs = np.cumsum([0, *sizes])
    total = int(offs[-1])
    sl = [slice(int(offs[i]), int(offs[i + 1])) for i in range(len(sizes))]
    big = np.zeros((total, total))
    l_theta = np.zeros((n, total))
    l_theta[:, sl[0]] = np.eye(n, npl)
    l_vprev = np.zeros((n, total))
    if aligned:
        l_vprev[:, sl[5].stop - n : sl[5].stop] = np.eye(n)  # v of tick k − 1 − d
        v_line = sl[5]
        big[v_line.start : v_line.start + n, sl[3]] += np.eye(n)
        for j in range(1, aligned):
            big[v_line.start + j * n : v_line.start + (j + 1) * n,
                v_line.start + (j - 1) * n : v_line.start + j * n] += np.eye(n)  # fmt: skip
    else:
        l_vprev[:, sl[3]] = np.eye(n)
    l_s = np.zeros((n, total))
    l_d = np.zeros((n, total))
    eo = int(offs[1])
    do = int(offs[2])
    for i, (ae, be, ce, de) in enumerate(blocks):
        k = ae.shape[0]
        xi = slice(eo, eo + k)
        u_i = np.vstack([l_theta[i], l_vprev[i]])  # estimator inputs [θ_i, v_prev_i]
        big[xi] += be @ u_i
        big[xi, xi] += ae
        row = np.zeros(total)
        row[xi] = ce[select]
        l_s[i] = row + de[select] @ u_i
        eo += k
    for i, (ad, bd, cd, dd) in enumerate(dob):
        k = ad.shape[0]
        xi = slice(do, do + k)
        u_i = np.vstack([l_s[i], l_vprev[i]])  # DOB inputs [θ̇s_i, v_prev_i]
        big[xi] += bd @ u_i
        big[xi, xi] += ad
        row = np.zeros(total)
        row[xi] = cd[0]
        l_d[i] = row + dd[0] @ u_i
        do += k
    kp, kd = np.broadcast_to(motion.gains.kp, (n,)), np.broadcast_to(motion.gains.kd, (n,))
    l_v = -kp[:, None] * l_theta - kd[:, None] * l_s - l_d
    l_tau = motion.dynamics.mass_matrix(theta0) @ l_v
    if stiffness is not None and np.any(stiffness):  # the model's gravity (none: the same loop)
        l_tau = l_tau + stiffness @ l_theta
    b = np.zeros((total, n))
    if delay:
        line = sl[4]
        b[line.start : line.start + n] = np.eye(n)
        for j in range(1, delay):
            big[
                line.start + j * n : line.start + (j + 1) * n, line.start + (j - 1) * n : line.start + j * n
            ] += np.eye(n)
        big[sl[0], line.stop - n : line.stop] += gamma
    else:
        b[sl[0]] = gamma
    big[sl[0], sl[0]] += phi
    big[sl[3]] += l_v
    v_input = b @ motion.dynamics.mass_matrix(theta0)  # an acceleration added to v: τ = M̂ v ...
    v_input[sl[3]] += np.eye(n)  # ... and v_prev
    return big, b, l_tau, v_input


def pole_summary(poles: np.ndarray, dt: float, worst: int = 3) -> dict[str, Any]:
    """Spectral radius, stability and the least-damped poles (Hz, damping ratio)."""
    with np.errstate(divide="ignore", invalid="ignore"):  # a pole at z = 0 (a delay): no frequency
        s = np.log(poles.astype(complex)) / dt
        freq = np.abs(s.imag) / (2 * np.pi)
        zeta = -s.real / np.maximum(np.abs(s), 1e-300)
    oscillatory = np.nonzero(freq > 0.1)[0]
    order = oscillatory[np.argsort(zeta[oscillatory])]
    seen: list[tuple[float, float]] = []
    for k in order:
        if all(abs(freq[k] - f) > 1e-6 for f, _ in seen):
            seen.append((float(freq[k]), float(zeta[k])))
        if len(seen) == worst:
            break
    radius = float(np.max(np.abs(poles)))
    return {"spectral_radius": radius, "stable": radius < 1.0,
            "least_damped": [{"frequency_hz": f, "damping": z} for f, z in seen]}  # fmt: skip


def _bode_figure(resp: dict[str, Any], path: Path, motors: Motors | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = resp["frequency_hz"]
    n = len(resp["model_ratio"])
    motors = Motors.default(n) if motors is None else motors
    fig, axes = plt.subplots(2, n, figsize=(max(10.0, 3.6 * n), 6), sharex=True, squeeze=False)
    styles = {"raw": ("0.6", "-"), "filtered": ("tab:blue", "--"), "observed": ("tab:green", ":"),
              "synthetic": ("tab:red", "-"), "notch": ("tab:purple", "-.")}  # fmt: skip
    for motor in range(n):
        for name, h in resp["model_error"].items():
            colour, ls = styles[name]
            axes[0, motor].semilogx(f, 20 * np.log10(np.abs(h[motor])), color=colour, ls=ls, label=name)
            axes[1, motor].semilogx(f, np.degrees(np.unwrap(np.angle(h[motor]))), color=colour, ls=ls)
        axes[0, motor].set_title(f"{motors.label(motor)}: estimate / true velocity (model ratio "
                                 f"{resp['model_ratio'][motor]:.3f})",
                                 fontsize=10 if n <= 2 else 8)  # fmt: skip
        axes[0, motor].set_ylim(-20, 10)
        axes[1, motor].set_ylim(-120, 60)
        axes[1, motor].set_xlabel("frequency [Hz]")
        for ax in axes[:, motor]:
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=100, format="png"))
    plt.close(fig)


def _pole_figure(poles: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(10, 5))
    circle = np.exp(1j * np.linspace(0, 2 * np.pi, 400))
    for a in (ax, zoom):
        a.plot(circle.real, circle.imag, color="k", lw=0.8)
        a.set_aspect("equal")
        a.grid(alpha=0.3)
    markers = dict(zip(poles, "o^sxD", strict=False))
    for name, z in poles.items():
        for a in (ax, zoom):
            a.scatter(z.real, z.imag, s=18, marker=markers[name], label=name, alpha=0.7)
    outside = {name: int(np.sum(np.abs(z) > 1.6)) for name, z in poles.items()}
    note = ", ".join(f"{name}: {k}" for name, k in outside.items() if k)
    ax.set_xlim(-1.6, 1.6)
    ax.set_ylim(-1.6, 1.6)
    if note:
        ax.text(-1.55, -1.5, f"poles beyond |z| = 1.6 (not shown): {note}", fontsize=8)
    zoom.set_xlim(0.85, 1.05)
    zoom.set_ylim(-0.12, 0.12)
    ax.set_title("closed-loop poles (z-plane)")
    zoom.set_title("near z = 1 (slow modes)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=100, format="png"))
    plt.close(fig)


MARGIN_KEYS = ("gain_db", "gain_reduction_db", "phase_deg", "delay_ms", "gain_crossover_hz",
               "phase_crossover_hz", "lower_phase_crossover_hz", "stability_margin")  # fmt: skip


def _loop_frequencies(scenario: dict[str, Any], points: int = 1200) -> np.ndarray:
    """Hz: log-spaced from 0.1 Hz to just below the Nyquist frequency of the servo."""
    return np.logspace(-1, np.log10(0.4999 * scenario["controller"]["rate_hz"]), points)


def _radial_unit(direction: float) -> np.ndarray:
    return np.array([np.cos(direction), np.sin(direction)])


def loop_analysis(
    scenario: dict[str, Any],
    folder: Path,
    *,
    radius: float | None = None,
    direction: float | None = None,
    theta: Any = None,
    points: int = 1200,
    refine: int = 401,
) -> dict[str, Any]:
    """The servo engineer's view of every feedback variant at rest at the :func:`operating_point`
    (the radial arm at ``radius`` m along ``direction`` rad, mid-stroke by default; else ``theta``
    or the neutral configuration): poles, margins (loop broken at each motor's torque, the others
    closed), S and T peaks, compliance, and the load-step and reference-step responses of the
    linearized loop, on ``points`` frequencies (the peaks of S and T refined on ``refine`` more).

    Writes poles.png, loop.png, sensitivity.png, compliance.png, steps.png and tracking.png into
    ``folder`` and
    returns the parts of analysis.json: ``loop``, ``margins``, ``disk_margins``
    (:func:`disk_margins_of`), ``sensitivity``, ``compliance``,
    ``load_step``, ``reference_step`` and ``tracking`` (units in the keys; per variant, lists per
    motor; a prismatic motor's in m and N where the keys say rad and N m). The wafer's figures are
    the radial arm's; on another robot the tool frame's position takes their place (``tool_*``) and
    the radial step is null, as ``notes`` says.
    """
    dt = 1.0 / scenario["controller"]["rate_hz"]
    freqs = _loop_frequencies(scenario, points)
    where = _where(radius, direction, theta)
    model = build_robot(scenario, controller=False)
    motors = Motors.of(model)
    point = operating_point(model, **where)
    poles, loops, responses, stiffness, compliances, loads, references = {}, {}, {}, {}, {}, {}, {}
    radial_steps, load_curves, tracking, tracking_summary, disks = {}, {}, {}, {}, {}
    p = "wafer" if model.is_radial_arm else "tool"
    for fb in FEEDBACK_VARIANTS:
        system = linear_system(sc.resolve(scenario, {"controller.feedback": fb}), **where)
        comp = compliance(system, freqs)
        compliances[fb] = comp
        diag = np.abs(np.diagonal(comp["link"], axis1=1, axis2=2))  # (F, n): load i -> link angle i
        stiffness[fb] = {
            "low_frequency_rad_per_nm": diag[0].tolist(),  # at the lowest frequency analysed
            "peak_rad_per_nm": diag.max(axis=0).tolist(),
            "peak_hz": freqs[diag.argmax(axis=0)].tolist(),
            f"{p}_peak_m_per_nm": comp[p].max(axis=0).tolist(),
            f"{p}_peak_hz": freqs[comp[p].argmax(axis=0)].tolist(),
        }
        step = load_step(system, motor=motors.shown)
        load_curves[fb] = step
        loads[fb] = {"motor": motors.shown + 1} | {
            k: step[k] for k in ("unstable", f"peak_{p}_m_per_nm", "peak_time_ms", "settling_time_ms")
        }
        unstable = _unstable(system)  # the responses are NaN: null in analysis.json
        per_motor = [reference_step(system, np.eye(len(system.link))[m]) for m in range(len(system.link))]
        if model.is_radial_arm:
            radial = radial_step(system, _radial_unit(point.direction))
            radial_figures = step_figures(radial["radial"], radial["t"])  # the wafer's radius, per metre
        else:
            radial, radial_figures = None, None
        radial_steps[fb] = {"radial": radial, "motor": per_motor}
        references[fb] = {
            "unstable": unstable,
            "radial": radial_figures,
            "motor": [step_figures(r["link"][:, m], r["t"]) for m, r in enumerate(per_motor)],  # link angle m
        }
        poles[fb] = scipy.linalg.eigvals(system.closed)
        responses[fb], loops[fb] = loop_margins_of(system, freqs, refine)
        disks[fb] = disk_margins_of(system, freqs, responses[fb], refine)
        n = len(system.link)
        tracking[fb] = {"with": tracking_response(system, freqs),
                        "without": tracking_response(system, freqs, compliance=np.zeros((n, n)))}  # fmt: skip
        at, off = (tracking_response(system, np.array(TRACKING_HZ), compliance=c)
                   for c in (None, np.zeros((n, n))))  # fmt: skip
        tracking_summary[fb] = {
            "frequency_hz": list(TRACKING_HZ),
            "unstable": unstable,
            "link_rad_per_rad": None if unstable else _diagonal_magnitude(at["link"]),
            "link_without_feedforward_rad_per_rad": None if unstable else _diagonal_magnitude(off["link"]),
            f"{p}_m_per_rad": None if unstable else at[p].tolist(),
        }
    _pole_figure(poles, folder / "poles.png")
    loop_figures(responses, freqs, folder, loops, motors, disks)
    short = point.description.removeprefix("at rest ")
    mid = point.source == "radius" and point.radius == MID_STROKE_RADIUS
    where_text = "closed loop, " + ("mid-stroke" if mid else short if len(short) < 60 else "at rest")
    compliance_figure(compliances, freqs, folder / "compliance.png", motors, where_text)
    step_figure(radial_steps, load_curves, folder / "steps.png", motors)
    tracking_figure(tracking, freqs, folder / "tracking.png", motors)
    notes = []
    if not model.is_radial_arm:
        notes.append("no radial kinematics (not the belt-driven wafer arm): the wafer's radial reference "
                     "step is left out (reference_step.<variant>.radial is null); compliance, load_step and "
                     "tracking give the tool frame's (x, y, z) position instead of the wafer's (tool_*, "
                     f"frame {model.spec.tool_frame!r})")  # fmt: skip
    if any(u == "m" for u in motors.units):
        notes.append("prismatic motors: their positions are in m and their forces in N where the keys say "
                     "rad and N m (per motor; see motors.units and motors.efforts)")  # fmt: skip
    return {
        "loop": {fb: pole_summary(z, dt) for fb, z in poles.items()},
        "margins": {
            fb: {k: m[k] for k in MARGIN_KEYS} for fb, m in loops.items()
        },  # per variant, per motor: dB, dB, deg, ms, Hz, Hz, Hz, min |1 + L|; broken at the torque
        # balanced (σ = 0) disk margins per variant: loop_at_a_time (per motor) and multiloop (every
        # loop perturbed at once): alpha, gain factors and dB (lower, upper), phase_deg, at_hz
        "disk_margins": disks,
        "sensitivity": {
            fb: {"peak_db": m["sensitivity_peak_db"], "peak_hz": m["sensitivity_peak_hz"],
                 "complementary_peak_db": m["complementary_peak_db"]}
            for fb, m in loops.items()
        },
        "compliance": stiffness,  # load torque on the link side of motor i -> its link angle / the wafer
        "load_step": loads,  # 1 N m on a motor's link side (motor 1; the arm's first motor on the radial
        # arm): the wafer's (tool's) deviation (m/(N m)), times (ms)
        "reference_step": references,  # overshoot (%), 10-90 % rise and 2 % settling times (ms)
        # sinusoidal reference, full feedforward (compliance as the scenario has it, and without):
        # |link error| per unit reference, per frequency then motor; the wafer's, m/rad
        "tracking": tracking_summary,
        "notes": notes,
    }  # fmt: skip


def step_figure(
    radial: dict[str, dict[str, Any]],
    load: dict[str, dict[str, Any]],
    path: Path,
    motors: Motors | None = None,
) -> None:
    """steps.png: every stable variant's answer to a reference step (the wafer's radial step on the
    radial arm, from :func:`radial_step`; else the step of one motor's reference, ``motors.shown``,
    its link position) and to a load step on that motor (the wafer's, or the tool's, deviation).

    ``radial`` per variant: :func:`radial_step`'s result, or {"radial": that or None, "motor": the
    :func:`reference_step` of each motor}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ref, dist) = plt.subplots(2, 1, figsize=(8, 6.5))
    first = next(iter(load.values()))
    point = "wafer" if "wafer" in first else "tool"
    motors = Motors.default(first["link"].shape[1]) if motors is None else motors
    k = motors.shown
    for name in radial:
        entry = radial[name]
        radial_ = entry.get("radial") if "motor" in entry else entry
        if (radial_ if radial_ is not None else entry["motor"][k])["unstable"]:
            ref.plot([], [], label=f"{name} (linearly unstable)")
            dist.plot([], [])
            continue
        if radial_ is not None:
            line = ref.plot(1e3 * radial_["t"], radial_["radial"], label=name)[0]
        else:
            own = entry["motor"][k]
            line = ref.plot(1e3 * own["t"], own["link"][:, k], label=name)[0]
        dist.plot(1e3 * load[name]["t"], 1e6 * load[name][point], color=line.get_color())
    ref.axhspan(0.98, 1.02, color="0.85", zorder=0)
    if point == "wafer":
        ref.set_ylabel("wafer radius / step")
        ref.set_title("Radial reference step, no feedforward (linearized; grey: ±2 %)")
    else:
        unit = motors.units[k]
        ref.set_ylabel(f"link position / step [{unit}/{unit}]")
        ref.set_title(
            f"Reference step on {motors.label(k)}, no feedforward (linearized; grey: ±2 %)", fontsize=10
        )
    ref.legend(fontsize=8)
    effort = motors.efforts[k]
    dist.set_ylabel(f"{point} deviation [µm/{effort.replace('N m', '(N m)')}]")
    dist.set_title(f"1 {effort} load step on {motors.label(k)}'s link side", fontsize=10)
    for ax in (ref, dist):
        ax.set_xlabel("time [ms]")
    _save(fig, path)


def _feasible(
    scenario: dict[str, Any],
    where: dict[str, Any],
    freqs_hz: np.ndarray,
    criteria: dict[str, float],
) -> dict[str, Any]:
    """Stability, the smallest phase margin and the largest Ms over the motors, and which criterion
    fails first (``failed``: None, "unstable", "phase margin", "Ms"), where (``at_hz``: the unstable
    pole's frequency, the gain crossover or the Ms peak) and at which ``motor`` (0-based)."""
    loop = linear_system(scenario, **where)
    poles = scipy.linalg.eigvals(loop.closed)
    if np.abs(poles).max() > 1.0:
        worst = poles[int(np.argmax(np.abs(poles)))]
        return {"phase_deg": None, "ms_db": None, "failed": "unstable", "motor": None,
                "at_hz": float(abs(np.angle(worst)) / (2 * np.pi * loop.dt))}  # fmt: skip
    _, m = loop_margins_of(loop, freqs_hz)
    phases = [np.inf if p is None else p for p in m["phase_deg"]]
    weak, peaky = int(np.argmin(phases)), int(np.argmax(m["sensitivity_peak_db"]))
    phase = None if np.isinf(phases[weak]) else float(phases[weak])
    ms = float(m["sensitivity_peak_db"][peaky])
    out = {"phase_deg": phase, "ms_db": ms, "failed": None, "motor": None, "at_hz": None}
    if phase is None or phase < criteria["phase_margin_deg"]:
        out |= {"failed": "phase margin", "motor": weak, "at_hz": m["gain_crossover_hz"][weak]}
    elif ms > criteria["sensitivity_peak_db"]:
        out |= {"failed": "Ms", "motor": peaky, "at_hz": m["sensitivity_peak_hz"][peaky]}
    return out


TUNING_KEYS = (
    "controller.pd.bandwidth_hz",
    "controller.dob.bandwidth_hz",
    "controller.observer.bandwidth_hz",
    "controller.filter.cutoff_hz",
    "controller.notch.center_hz",
    "plant.flex.frequency_hz",
)  # the bandwidths an engineer tunes, and the plant's mode (how far it may move)
_BANDWIDTHS = {
    "controller.pd.bandwidth_hz": "PD bandwidth",
    "controller.dob.bandwidth_hz": "disturbance-observer bandwidth",
    "controller.observer.bandwidth_hz": "observer bandwidth",
    "controller.filter.cutoff_hz": "corrector filter cutoff",
    "controller.notch.center_hz": "notch centre",
    "plant.flex.frequency_hz": "structural mode",
}
SCAN_SPAN = 8.0  # each parameter is scanned from its value / 8 to its value × 8


def _edge(check: Any, inside: float, outside: float, steps: int = 5) -> tuple[float, dict[str, Any]]:
    """Bisect (in log) between a feasible and an infeasible value: the last feasible value, and the
    check of the nearest infeasible one (what fails there, at what frequency)."""
    failing = check(outside)
    for _ in range(steps):
        middle = float(np.sqrt(inside * outside))
        result = check(middle)
        if result["failed"] is None:
            inside = middle
        else:
            outside, failing = middle, result
    return inside, failing


def _allowed(scenario: dict[str, Any], key: str, values: np.ndarray) -> np.ndarray:
    """The values of ``key`` the scenario's ranges allow (e.g. a filter below the Nyquist frequency)."""
    keep = []
    for v in values:
        try:
            sc.resolve(scenario, {key: float(v)})
        except InputError:
            continue
        keep.append(v)
    return np.asarray(keep)


def _runs(values: list[float], ok: list[bool]) -> list[tuple[float, float]]:
    """The contiguous runs of ``ok`` values, as (first, last)."""
    runs: list[tuple[float, float]] = []
    for v, good, previous in zip(values, ok, [False, *ok[:-1]], strict=True):
        if good:
            runs.append((runs.pop()[0], v) if previous else (v, v))
    return runs


def _label(key: str, variant: str) -> str:
    if key == "controller.filter.cutoff_hz" and variant != "model-correction":
        return "low-pass filter cutoff"
    return _BANDWIDTHS[key]


def tuning_guidance(
    scenario: dict[str, Any],
    *,
    radius: float | None = None,
    direction: float | None = None,
    theta: Any = None,
    phase_margin_deg: float = 30.0,
    sensitivity_peak_db: float = 6.0,
    points: int = 17,
) -> dict[str, Any]:
    """Which values of each bandwidth keep the scenario's loop stable with margin, the others fixed.

    Each of :data:`TUNING_KEYS` that acts on the scenario's feedback variant (changing it changes
    the loop transfer at the torque input) is scanned over ``points`` log-spaced values from its
    value / 8 to × 8, within the key's allowed range; the feasible interval around the current value
    (stable, phase margin ≥ ``phase_margin_deg`` degrees and Ms ≤ ``sensitivity_peak_db`` dB at every
    motor) is refined by bisection to under 1 %. Beyond each bound the failing criterion is named
    with where it fails (frequency, motor), and the bound is given as a ratio to the other bandwidths
    in play (context, not a rule: move another bandwidth and the bound moves).

    Returns plain data: ``criteria``, ``current`` (phase margin, Ms, failed), ``parameters`` (per
    key: value, scanned, low, high, ``*_limited_by``, ``*_at_hz``, ``*_motor``, ``*_ratios``; None:
    beyond the scan; or, if the current value fails, ``feasible_ranges``) and ``statements``.
    """
    criteria = {"phase_margin_deg": phase_margin_deg, "sensitivity_peak_db": sensitivity_peak_db}
    where = _where(radius, direction, theta)
    freqs = _loop_frequencies(scenario, points=600)
    variant = scenario["controller"]["feedback"]

    def check(key: str, value: float) -> dict[str, Any]:
        return _feasible(sc.resolve(scenario, {key: value}), where, freqs, criteria)

    probes = np.logspace(0, np.log10(0.45 * scenario["controller"]["rate_hz"]), 12)

    def loop_at(changed: dict[str, Any]) -> np.ndarray:
        loop = linear_system(changed, **where)
        motors = range(loop.b.shape[1])
        return np.stack([loop_response(loop.a, loop.b, loop.c, loop.dt, m, probes) for m in motors])

    base = loop_at(scenario)

    def acts(key: str, value: float) -> bool:  # it changes the loop seen at the torque input
        moved = _allowed(scenario, key, np.array([value * 1.5, value / 1.5]))[0]
        return not np.allclose(loop_at(sc.resolve(scenario, {key: float(moved)})), base, rtol=1e-9, atol=0)

    values = {key: float(sc.get(scenario, key)) for key in TUNING_KEYS}
    values = {k: v for k, v in values.items() if v > 0 and acts(k, v)}  # set, and used by the variant
    current = _feasible(scenario, where, freqs, criteria)
    parameters: dict[str, Any] = {}
    for key, value in values.items():
        grid = value * np.logspace(-np.log10(SCAN_SPAN), np.log10(SCAN_SPAN), points)
        grid[points // 2] = value
        grid = _allowed(scenario, key, grid)
        ok = [check(key, float(v))["failed"] is None for v in grid]
        centre = int(np.argmin(np.abs(grid - value)))
        entry: dict[str, Any] = {"value": value, "scanned": [float(grid[0]), float(grid[-1])]}
        if not ok[centre]:
            entry["feasible_ranges"] = _runs([float(v) for v in grid], ok)
            parameters[key] = entry
            continue
        lo, hi = centre, centre
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi < len(grid) - 1 and ok[hi + 1]:
            hi += 1
        probe = partial(check, key)
        for side, k, step in (("low", lo, -1), ("high", hi, 1)):
            if k + step < 0 or k + step >= len(grid):
                edge, failing = None, {"failed": None, "at_hz": None, "motor": None}
            else:
                edge, failing = _edge(probe, float(grid[k]), float(grid[k + step]))
            entry[side] = edge
            entry[f"{side}_limited_by"] = failing["failed"]
            entry[f"{side}_at_hz"] = failing["at_hz"]
            entry[f"{side}_motor"] = None if failing["motor"] is None else failing["motor"] + 1
            others = {o: v for o, v in values.items() if o != key}
            entry[f"{side}_ratios"] = {o: None if edge is None else edge / v for o, v in others.items()}
        parameters[key] = entry
    statements = [_statement(key, entry, current, criteria, variant) for key, entry in parameters.items()]
    return {"criteria": criteria, "variant": variant, "current": current, "parameters": parameters,
            "statements": statements}  # fmt: skip


def _failure(failed: str, at_hz: float | None, motor: int | None, criteria: dict[str, float]) -> str:
    """A failed criterion in words, with where it fails."""
    where = "" if at_hz is None else f" at {at_hz:.3g} Hz" + ("" if motor is None else f", motor {motor}")
    return {
        "Ms": f"Ms exceeds {criteria['sensitivity_peak_db']:g} dB{where}",
        "phase margin": f"the phase margin falls below {criteria['phase_margin_deg']:g}°{where}",
        "unstable": f"the loop is unstable (a pole{where})",
    }[failed]


def _statement(
    key: str, entry: dict[str, Any], current: dict[str, Any], criteria: dict[str, float], variant: str
) -> str:
    """One sentence: the feasible range of ``key``, what fails beyond each bound and where, and the
    bounds relative to the other bandwidths."""
    value, name = entry["value"], _label(key, variant)
    if "feasible_ranges" in entry:
        runs = [f"{a:.3g} Hz" if a == b else f"{a:.3g}–{b:.3g} Hz" for a, b in entry["feasible_ranges"]]
        where = f"; in the scan it holds only at {' and '.join(runs)}" if runs else "; nowhere in the scan"
        failed = _failure(current["failed"], current["at_hz"],
                          None if current["motor"] is None else current["motor"] + 1, criteria)  # fmt: skip
        return f"{key} = {value:g} Hz ({name}): {failed}{where}."

    def span(side: str) -> str:
        if entry[side] is not None:
            return f"{entry[side]:.3g} Hz"
        end = entry["scanned"][side == "high"]
        return f"{'below' if side == 'low' else 'above'} {end:.3g} Hz (the scan's end)"

    def bound(side: str) -> str:
        if entry[side] is None:
            return ""
        ratios = ", ".join(f"{r:.2f} × the {_label(o, variant)}" for o, r in entry[f"{side}_ratios"].items())
        limit = [entry[f"{side}_{k}"] for k in ("limited_by", "at_hz", "motor")]
        failed = _failure(*limit, criteria)
        where = "Below" if side == "low" else "Above"
        return f" {where} {entry[side]:.3g} Hz {failed}; the bound is {ratios}."

    subject = "this tuning holds for a mode" if key.startswith("plant.") else "the criteria hold"
    room = [f"× {entry['high'] / value:.2f} up" if entry["high"] else "",
            f"÷ {value / entry['low']:.2f} down" if entry["low"] else ""]  # fmt: skip
    headroom = ", ".join(r for r in room if r)
    return (f"{key} = {value:g} Hz ({name}): {subject} from {span('low')} to {span('high')}."
            + bound("low") + bound("high") + (f" Headroom {headroom}." if headroom else ""))  # fmt: skip


def analyze(
    scenario: dict[str, Any],
    out: str | Path,
    *,
    radius: float | None = None,
    direction: float | None = None,
    theta: Any = None,
    phase_margin_deg: float = 30.0,
    sensitivity_peak_db: float = 6.0,
    quick: bool = False,
) -> dict[str, Any]:
    """Write analysis.json and the figures (estimators, poles, loop, sensitivity, compliance, steps)
    for a resolved scenario at rest at the :func:`operating_point`: the radial arm's wafer at
    ``radius`` (m, default mid-stroke) along ``direction`` (rad); any robot at ``theta`` (N values,
    rad or m), by default its neutral configuration. ``phase_margin_deg`` and
    ``sensitivity_peak_db`` are the tuning guidance's criteria; ``quick``: the loop on 300
    frequencies instead of 1200 (the S and T peaks refined on 41 instead of 401) and no tuning
    guidance (``guidance`` null). Returns the summary."""
    folder = Path(out)
    where = _where(radius, direction, theta)
    freqs = np.logspace(-0.5, np.log10(0.45 * scenario["controller"]["rate_hz"]), 300)
    resp = estimator_response(scenario, freqs, **where)
    dt = 1.0 / scenario["controller"]["rate_hz"]
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    marks = [1.0, 5.0, 10.0, 20.0, 50.0]
    at = {f"{m:g}_hz": int(np.argmin(np.abs(freqs - m))) for m in marks}
    estimators = {
        name: {
            key: {
                "gain_db": (20 * np.log10(np.abs(h[:, k]))).tolist(),
                "phase_deg": np.degrees(np.angle(h[:, k])).tolist(),
            }
            for key, k in at.items()
        }
        for name, h in resp["model_error"].items()
    }  # fmt: skip
    plant = build_plant(scenario)
    model = plant.model
    n = model.nq
    motors = Motors.of(model)
    point = operating_point(model, **where)
    theta0 = point.theta
    lin = _linearized(scenario, where)
    guidance = None if quick else tuning_guidance(scenario, **where, phase_margin_deg=phase_margin_deg,
                                                  sensitivity_peak_db=sensitivity_peak_db)  # fmt: skip
    _bode_figure(resp, folder / "estimators.png", motors)
    points, refine = (300, 41) if quick else (1200, 401)
    loop = loop_analysis(scenario, folder, **where, points=points, refine=refine)
    has_gravity = bool(np.any(lin["tau0"]) or np.any(model.gravity(theta0)))
    if quick:
        loop["notes"].append("quick: the loop on 300 frequencies (not 1200), the S and T peaks refined on 41 "
                             "(not 401), no tuning guidance")  # fmt: skip
    if has_gravity:
        loop["notes"].append(
            "gravity: linearized at the loaded rest (springs twisted by g, the motors holding "
            "gravity.holding_torque), with the plant's gravity stiffness and the computed torque's own "
            "(gravity.stiffness, gravity.controller_stiffness); natural_frequencies_hz are the springs' "
            "modes without gravity stiffness"
        )
    summary = {
        "schema": "ddrobot.analysis/1",
        "configuration": point.description,
        "operating_point": {"source": point.source, "theta": theta0.tolist()},
        "radius_m": point.radius,
        "direction_rad": point.direction,
        "motors": {"names": list(motors.names), "kinds": list(model.joint_kinds), "units": list(motors.units),
                   "efforts": list(motors.efforts), "shown": motors.shown + 1,
                   "point": "wafer" if model.is_radial_arm else "tool",
                   "tool_frame": model.spec.tool_frame},  # fmt: skip
        "model_ratio": resp["model_ratio"].tolist(),
        "estimators_with_model_error": estimators,
        "gravity": {
            "included": True,  # a robot without gravity: zeros
            "holding_torque": lin["tau0"].tolist(),  # N m (N), the motors at rest
            "spring_twist": (lin["theta_encoder"] - theta0).tolist(),  # rad (m): rotor − link side
            "stiffness": (_jacobian_of(model.gravity, theta0) if has_gravity else np.zeros((n, n))).tolist(),
            "controller_stiffness": lin["controller_stiffness"].tolist(),  # ∂(M̂ v₀ + ĝ)/∂θ at the encoder
        },
        **loop,
        "guidance": guidance,
        "natural_frequencies_hz": plant.natural_frequencies(theta0),
        "firmware": {
            "dt_s": dt,
            "estimator": servo.estimator.discrete.coefficients(),
            "estimator_outputs": list(ESTIMATE_NAMES[: servo.estimator.discrete.ny]),
            "disturbance_observer": None
            if servo.motion.dob is None
            else servo.motion.dob.discrete.coefficients(),
            "kp": np.broadcast_to(servo.motion.gains.kp, (n,)).tolist(),
            "kd": np.broadcast_to(servo.motion.gains.kd, (n,)).tolist(),
        },
    }  # fmt: skip
    write_json(folder / "analysis.json", summary)
    return summary


def write_estimator_figure(resp: dict[str, Any], path: Path, motors: Motors | None = None) -> None:
    """The Bode plot of :func:`estimator_response` (model error) as a PNG (the analyze figure)."""
    _bode_figure(resp, path, motors)


def estimator_error_summary(resp: dict[str, Any], cutoff_hz: float) -> dict[str, Any]:
    """Where each estimate departs from the true velocity under the model error, per motor.

    From :func:`estimator_response`: the largest gain (dB) and the largest phase lead (deg) of
    estimate / true and the frequencies where they occur (over the response's frequencies), and at
    1 Hz, ``cutoff_hz`` / 4, ``cutoff_hz`` (the corrector filter's ωc / 2π) and 2 × ``cutoff_hz``
    the gain, the phase and the relative error |estimate / true − 1|: an error that grows with
    frequency is high-pass.
    """
    f = np.asarray(resp["frequency_hz"])
    marks = {"1": 1.0, "cutoff/4": cutoff_hz / 4, "cutoff": cutoff_hz, "2 cutoff": 2 * cutoff_hz}
    at = {label: int(np.argmin(np.abs(f - hz))) for label, hz in marks.items()}
    out: dict[str, Any] = {"cutoff_hz": cutoff_hz, "model_ratio": np.asarray(resp["model_ratio"]).tolist(),
                           "marks_hz": {k: float(f[i]) for k, i in at.items()}, "estimates": {}}  # fmt: skip
    for name, h in resp["model_error"].items():
        per_motor = []
        for hm in h:
            gain = 20 * np.log10(np.abs(hm))
            phase = np.degrees(np.unwrap(np.angle(hm)))
            kg, kp = int(np.argmax(gain)), int(np.argmax(phase))
            per_motor.append({
                "peak_gain_db": float(gain[kg]), "peak_gain_hz": float(f[kg]),
                "peak_lead_deg": float(phase[kp]), "peak_lead_hz": float(f[kp]),
                "gain_db": {k: float(gain[i]) for k, i in at.items()},
                "phase_deg": {k: float(phase[i]) for k, i in at.items()},
                "relative_error": {k: float(np.abs(hm[i] - 1)) for k, i in at.items()},
            })  # fmt: skip
        out["estimates"][name] = per_motor
    return out
