"""The closed loop of Fig. 2: trajectory → motion controller → plant → encoder → velocity estimators.

The plant is integrated over each servo period with the torque held (zero-order hold); the
controller sees only encoder readings. A diverging loop stops early and is reported. Three engines
run the same loop:

- ``c``: the generated engine (:mod:`ddrobot.engine`), the plant and servo printed as C from the
  symbolic model and the whole loop in C, RK4 with substeps (the default where a C compiler is);
- ``numba`` (also called ``compiled``): the numba kernels of :mod:`ddrobot.kernels`, the same
  loop (the default without a C compiler, announced once);
- ``python``: ``ServoController.step`` + ``Plant.rhs`` under any
  :class:`~ddrobot.integrate.Stepper` method, scipy's adaptive integrators included: the reference.

``sim.substeps = "auto"`` takes the RK4 substeps from the plant's fastest eigenvalue
(:mod:`ddrobot.engine.substeps`); a fixed number is checked against them before the run.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers import (
    ComplianceFeedforward,
    DisturbanceObserver,
    Gains,
    LowPassFilter,
    MotionController,
    NotchFilter,
    ServoController,
    StateObserver,
    VelocityEstimator,
)
from ddrobot import fast_loop as fl
from ddrobot import kernels
from ddrobot.engine import substeps as rk4_substeps
from ddrobot.engine.build import NoCompiler
from ddrobot.errors import InputError
from ddrobot.fast_dynamics import UnsupportedModel
from ddrobot.flex import FlexibleDrive, sides
from ddrobot.integrate import IntegrationError, Stepper
from ddrobot.kinematics import MID_STROKE_RADIUS, wafer_motion
from ddrobot.metrics import ESTIMATES, compute_metrics
from ddrobot.model import RobotModel
from ddrobot.moves import build_robot_move
from ddrobot.plant import Friction, LoadDisturbance, Plant, PlantParams, Ripple
from ddrobot.references import tool_positions
from ddrobot.robots import build_robot
from ddrobot.sensors import Encoder
from ddrobot.trajectory import Reference

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "ENGINES",
    "HZ",
    "MOTOR_SIGNALS",
    "LoopResult",
    "RunResult",
    "StopRules",
    "build_feedforward",
    "build_plant",
    "build_robot",
    "build_servo",
    "choose_engine",
    "compile_kernels",
    "forget_runs",
    "run_compiled_loop",
    "simulate",
]

HZ = 2 * np.pi  # rad/s per Hz
MOTOR_SIGNALS = (
    "theta_ref", "dtheta_ref", "ddtheta_ref", "theta_ref_rotor", "theta_rotor", "dtheta_rotor", "theta_link",
    "dtheta_link", "ddtheta_link", "theta_encoder", *(f"velocity_{e}" for e in ESTIMATES),
    "velocity_feedback", "v", "d_hat", "tau", "tau_applied", "saturated", "twist",
)  # fmt: skip


def build_plant(scenario: dict[str, Any], urdf_xml: str | None = None) -> Plant:
    """The plant (truth) of a resolved scenario."""
    p = scenario["plant"]
    model = build_robot(scenario, controller=False, urdf_xml=urdf_xml)
    flex, distal = None, None
    if p["flex"]["enabled"]:
        distal = p["flex"]["distal_fraction"] if p["flex"]["reading"] == "distal" else None
        if p["flex"]["stiffness"]:
            k = np.asarray(p["flex"]["stiffness"])
            omega = HZ * p["flex"]["frequency_hz"]
            flex = FlexibleDrive(k, (2 * p["flex"]["damping"] / omega) * k)
        else:  # a property of the drive: set on the robot as built, then payloads move the modes
            flex = _springs(build_robot(scenario, controller=False, urdf_xml=urdf_xml, as_built=True),
                            distal, p["flex"]["frequency_hz"], p["flex"]["damping"])  # fmt: skip
    fr, rp, ds = p["friction"], p["ripple"], p["disturbance"]
    linear = np.array([kind == "prismatic" for kind in model.joint_kinds])
    wavenumber = np.where(linear, 2 * np.pi * rp["cycles_per_m"], rp["cycles_per_rev"])
    if fr["smoothing"] <= 0:
        raise InputError(f"plant.friction.smoothing: {fr['smoothing']} rad/s must be > 0")
    params = PlantParams(
        friction=Friction(np.array(fr["coulomb"]), np.array(fr["viscous"]), fr["smoothing"])
        if any(fr["coulomb"]) or any(fr["viscous"])
        else None,
        ripple=Ripple(np.array(rp["amplitude"]), wavenumber) if any(rp["amplitude"]) else None,
        load=LoadDisturbance(
            np.array(ds["load_torque"]),
            ds["start_s"],
            np.array(ds["sine_amplitude"]),
            HZ * ds["sine_frequency_hz"],
        )
        if any(ds["load_torque"]) or any(ds["sine_amplitude"])
        else None,
        torque_limit=np.array(p["torque_limit"]),
        current_lag_s=p["current_loop_lag_s"],
    )
    return Plant(model, flex, params, distal)


def _springs(model: RobotModel, distal: float | None, frequency_hz: float, damping: float) -> FlexibleDrive:
    """The springs whose lowest mode (locked-rotor; free for a ``distal`` split) is at
    ``frequency_hz`` on ``model`` at its neutral configuration (mid-stroke on the radial arm)."""
    rotor_side, link = sides(model, distal)
    theta = model.neutral()
    return FlexibleDrive.from_frequency(link, theta, HZ * frequency_hz, damping, rotor_side)


def build_feedforward(scenario: dict[str, Any], model: RobotModel) -> ComplianceFeedforward:
    """The compliance feedforward of a resolved scenario on the controller's ``model``.

    With ``controller.feedforward.from_model``: C = K̂⁻¹ M̂_link(θ) at the neutral configuration
    (mid-stroke on the radial arm), from the
    controller's model split where ``controller.feedforward.reading`` puts the spring and springs
    K̂ set by its estimate ``frequency_hz`` of the mode (the rule of ``plant.flex``).
    """
    ff = scenario["controller"]["feedforward"]
    if not ff["from_model"]:
        return ComplianceFeedforward(np.asarray(ff["compliance_s2"], dtype=float))
    distal = ff["distal_fraction"] if ff["reading"] == "distal" else None
    springs = _springs(model, distal, ff["frequency_hz"], 0.0)
    link = sides(model, distal)[1]
    theta = model.neutral()
    return ComplianceFeedforward(link.mass_matrix(theta) / springs.stiffness[:, None])


def build_encoder(scenario: dict[str, Any], model: RobotModel) -> Encoder:
    """The encoders of a resolved scenario: rotary ones, linear ones (counts per metre) on
    prismatic axes."""
    s = scenario["sensor"]
    linear = tuple(kind == "prismatic" for kind in model.joint_kinds)
    return Encoder(s["counts_per_rev"], s["noise_counts"], s["seed"], s["counts_per_m"], linear)


def build_servo(scenario: dict[str, Any], model: RobotModel) -> ServoController:
    """Velocity estimators + computed-torque controller of a resolved scenario (rad/s API)."""
    c = scenario["controller"]
    dt = 1.0 / c["rate_hz"]
    try:
        observer = StateObserver(HZ * c["observer"]["bandwidth_hz"], c["observer"]["damping"], dt)
        lowpass = LowPassFilter(HZ * c["filter"]["cutoff_hz"], c["filter"]["damping"], dt)
        notch = NotchFilter(HZ * _per_motor(c["notch"], "center"), HZ * _per_motor(c["notch"], "width"), dt)
        estimator = VelocityEstimator(observer, lowpass, c["feedback"], notch)
        gains = Gains.from_bandwidth(HZ * c["pd"]["bandwidth_hz"], c["pd"]["damping"])
        dob_hz = c["dob"]["bandwidth_hz"]
        dob = DisturbanceObserver(HZ * dob_hz, dt) if dob_hz > 0 else None
        limit = np.array(scenario["plant"]["torque_limit"])
        motion = MotionController(model, gains, dob=dob, torque_limit=limit)
        aligned = int(c["delay_samples"]) if c["observer"]["delay_aligned"] else 0
        return ServoController(estimator, motion, delay_samples=aligned)
    except ValueError as exc:
        raise InputError(f"controller: {exc}") from None


def _per_motor(table: dict[str, Any], name: str) -> float | np.ndarray:
    """The notch's ``name`` (``center`` or ``width``, Hz): ``<name>s_hz`` per motor if given and not
    all equal, else the one value every motor shares."""
    values = table.get(f"{name}s_hz") or [table[f"{name}_hz"]]
    return float(values[0]) if len(set(values)) == 1 else np.asarray(values, dtype=float)


FILTERED_FEEDBACK = ("conventional", "notch")  # the variants whose velocity feedback ends in F


def filters_reference(controller: dict[str, Any]) -> bool:
    """Whether ``controller.filter.on_reference`` acts on this controller: it is set and the feedback
    is one of :data:`FILTERED_FEEDBACK` (for model correction, the observer and raw it is a no-op)."""
    on = bool(controller["filter"].get("on_reference", False))
    return on and controller["feedback"] in FILTERED_FEEDBACK


def reference_velocity(scenario: dict[str, Any], dtheta_ref: np.ndarray) -> np.ndarray:
    """The reference velocity the servo's D term compares with its feedback, rad/s, shape (N, n).

    With ``controller.filter.on_reference`` on a filtered-feedback loop (conventional, notch) the
    sampled θ̇r passes through the same discrete low-pass F as the measured velocity (the
    estimator's :class:`~controllers.LowPassFilter`: cut-off, damping and rate of
    ``controller.filter``), started at rest at θ̇r[0]; otherwise ``dtheta_ref`` unchanged. F is
    linear and time-invariant and θ̇r is known before the run, so filtering the whole sequence
    here equals filtering it inside each servo tick (sample k of the output depends on samples
    0..k only): the tick, the kernels, the generated engine and the exported C are unchanged, and
    a drive using this feeds its servo the filtered θ̇r. On the notch loop only F is applied (the
    notch has unity gain at DC and far from its centre, where θ̇r lives).
    """
    c = scenario["controller"]
    if not filters_reference(c):
        return dtheta_ref
    lowpass = LowPassFilter(HZ * c["filter"]["cutoff_hz"], c["filter"]["damping"], 1.0 / c["rate_hz"])
    return lowpass.run(np.asarray(dtheta_ref, dtype=float))


@dataclass(frozen=True)
class RunResult:
    """A finished run: metrics (plain data), the per-tick time series and the resolved scenario."""

    metrics: dict[str, Any]
    timeseries: pd.DataFrame | None
    scenario: dict[str, Any]


def simulate(
    scenario: dict[str, Any],
    *,
    progress: bool = False,
    urdf_xml: str | None = None,
    keep_timeseries: bool = True,
) -> RunResult:
    """Run one resolved scenario.

    Parameters
    ----------
    scenario : dict
        A resolved scenario (:func:`ddrobot.scenario.resolve`).
    progress : bool
        Show a progress bar on stderr.
    urdf_xml : str, optional
        URDF text to use instead of reading ``robot.urdf`` (workers on other machines).
    keep_timeseries : bool
        Build the per-tick DataFrame (``False``: metrics only, as sweeps need; ``timeseries`` is
        then None).

    Examples
    --------
    The paper's radial move, shortened to 0.1 s of motion and 0.05 s of settling:

    >>> from ddrobot import scenario as sc
    >>> run = simulate(sc.resolve(None, {"trajectory.duration_s": 0.1, "trajectory.settle_s": 0.05}))
    >>> run.metrics["feedback"], run.metrics["diverged"], len(run.timeseries)
    ('model-correction', False, 301)
    >>> round(float(run.timeseries["t"].iloc[-1]), 6)
    0.15
    """
    wall0 = time.perf_counter()
    c, sim, traj = scenario["controller"], scenario["sim"], scenario["trajectory"]
    if not c["rate_hz"] > 0:
        raise InputError(f"controller.rate_hz: {c['rate_hz']} must be > 0")
    if c["delay_samples"] < 0:
        raise InputError(f"controller.delay_samples: {c['delay_samples']} must be ≥ 0")
    settle = traj.get("settle_s", 0.0)
    if not settle >= 0:
        raise InputError(f"trajectory.settle_s: {settle} must be ≥ 0")
    dt = 1.0 / c["rate_hz"]
    plant = _remembered("plant", (scenario["robot"], scenario["plant"], urdf_xml),
                        lambda: build_plant(scenario, urdf_xml))  # fmt: skip
    servo = _remembered("servo", (scenario["robot"], scenario["plant"], scenario["controller"], urdf_xml),
                        lambda: build_servo(scenario, build_robot(scenario, controller=True, urdf_xml=urdf_xml)))  # fmt: skip  # noqa: E501
    in_c = c.get("implementation", "python") != "python"
    if in_c:  # the exported C servo, compiled, closes the loop (the readable one; docs/export.md)
        from ddrobot.export import c_servo

        servo = c_servo(servo, scenario)
    encoder = build_encoder(scenario, plant.model)
    move = build_robot_move(traj)
    n_ticks = int(round((move.duration + settle) / dt)) + 1
    ref = _sampled(move, traj, n_ticks, dt, plant.model)
    rotor = build_feedforward(scenario, servo.motion.dynamics).rotor_reference(
        ref.theta, ref.dtheta, ref.ddtheta, dt
    )
    # issue 31 (controller.filter.on_reference): the D term's reference velocity through the same F
    command = dataclasses.replace(ref, theta=rotor[0], dtheta=reference_velocity(scenario, rotor[1]),
                                  ddtheta=rotor[2])  # fmt: skip
    rules = StopRules(sim["max_velocity"], sim["max_twist"], sim["stop_on_saturation"])
    loop_args = {"plant": plant, "servo": servo, "encoder": encoder, "ref": command, "dt": dt,
                 "delay": c["delay_samples"], "rules": rules, "progress": progress}  # fmt: skip
    engine = "python" if in_c else choose_engine(sim)
    generated = None
    if engine == "c":
        try:
            generated = engine_loop(plant, servo, scenario)
        except NoCompiler as exc:
            if sim["engine"] == "c":
                raise
            _announce_fallback(str(exc))
            engine = "numba"
        except UnsupportedModel:
            if sim["engine"] == "c":
                raise
            engine = "python"
    choice = choose_substeps(sim, plant, dt, ref.theta[0], generated) if sim["integrator"] == "rk4" else None
    substeps = choice.substeps if choice is not None else 1
    loop0 = time.perf_counter()
    if engine in ("c", "numba"):
        try:
            loop = run_compiled_loop(**loop_args, substeps=substeps, generated=generated)
        except UnsupportedModel:
            if sim["engine"] in ("numba", "compiled"):
                raise
            engine = "python"
    if engine == "python":
        stepper = Stepper(plant.rhs, sim["integrator"], sim["rtol"], sim["atol"], substeps)
        loop = _run_loop(**loop_args, stepper=stepper)
    loop_wall = time.perf_counter() - loop0
    log, n_done = loop.log, loop.ticks
    diverged_at, saturated_at = loop.diverged_at, loop.saturated_at
    frame, arrays = _timeseries(log, ref, command, plant, n_done, keep_timeseries)
    sim_time = float(arrays["t"][-1])
    metrics = {
        "feedback": c["feedback"],
        **compute_metrics(
            arrays, move.duration, scenario["plant"]["wafer_friction"],
            scenario["metrics"]["settle_band_m"], scenario["metrics"]["slip_margin"],
        ),  # fmt: skip
        "diverged": diverged_at is not None,
        "diverged_at_s": diverged_at,
        "stopped_on_saturation_at_s": saturated_at,
        "natural_frequencies_hz": plant.natural_frequencies(
            plant.model.neutral()
            if ref.direction is None
            else plant.model.inverse_kinematics(MID_STROKE_RADIUS, float(ref.direction[0]))
        ),
        "sim_time_s": sim_time,
        "move_time_s": move.duration,
        "engine": engine,
        "substeps": None if choice is None else choice.as_metrics(),
        "rhs_evaluations_per_tick": loop.rhs_evaluations / max(n_done - 1, 1),
        "wall_time_s": time.perf_counter() - wall0,
        "loop_wall_time_s": loop_wall,
    }
    metrics["real_time_factor"] = sim_time / metrics["wall_time_s"]
    return RunResult(metrics, frame, scenario)


_BUILT: OrderedDict[tuple, Any] = OrderedDict()


def _remembered(kind: str, inputs: tuple, build: Any) -> Any:
    """``build()`` remembered by the scenario tables it reads (``inputs``, compared as JSON): the
    plant and the servo are immutable, and the runs of a tuning trial or of repeated cases share
    them (the servo's discretization is most of a run's set-up)."""
    import json

    key = (kind, json.dumps(inputs, sort_keys=True, default=str))
    if key in _BUILT:
        _BUILT.move_to_end(key)
        return _BUILT[key]
    _BUILT[key] = value = build()
    if len(_BUILT) > SAMPLED_KEPT:
        _BUILT.popitem(last=False)
    return value


def forget_runs() -> None:
    """Forget the plants, servos, C loops, references and eigenvalues this process remembers
    between runs (:func:`simulate` rebuilds them as needed; for tests and memory)."""
    _BUILT.clear()
    _SAMPLED.clear()
    _EIGENVALUES.clear()


_SAMPLED: OrderedDict[tuple, tuple[Any, Reference]] = OrderedDict()
SAMPLED_KEPT = 16  # references a process remembers (a sweep's cases share a few moves)


def _sampled(move: Any, traj: dict[str, Any], n_ticks: int, dt: float, model: RobotModel) -> Reference:
    """``move`` sampled at the n_ticks servo instants on ``model``, remembered by the trajectory
    table, the ticks and the (immutable, cached) model: the cases of a sweep or a tuning that
    share a move share its reference. The arrays are made read-only."""
    import json

    key = (json.dumps(traj, sort_keys=True, default=str), n_ticks, dt, id(model))
    hit = _SAMPLED.get(key)
    if hit is not None and hit[0] is model:
        _SAMPLED.move_to_end(key)
        return hit[1]
    ref = move.sample(np.arange(n_ticks) * dt, model)
    for value in vars(ref).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    _SAMPLED[key] = (model, ref)
    if len(_SAMPLED) > SAMPLED_KEPT:
        _SAMPLED.popitem(last=False)
    return ref


@dataclass(frozen=True)
class StopRules:
    """When a run stops early: a rotor faster than ``max_velocity`` (rad/s) or a spring twist above
    ``max_twist`` (rad) means divergence; ``stop_on_saturation`` ends it at the first clipped torque
    (searches that exclude saturated runs need no more of it)."""

    max_velocity: float
    max_twist: float
    stop_on_saturation: bool = False


ENGINES = ("auto", "c", "numba", "compiled", "python")


def choose_engine(sim: dict[str, Any]) -> str:
    """``c``, ``numba`` or ``python`` for the ``sim`` table (``auto``: c for rk4; ``compiled`` is
    the numba engine's older name)."""
    engine, integrator = sim["engine"], sim["integrator"]
    if engine not in ENGINES:
        raise InputError(f"sim.engine: {engine!r} is not allowed; use one of {', '.join(ENGINES)}")
    if engine in ("c", "numba", "compiled") and integrator != "rk4":
        raise InputError(
            f"sim.engine: {engine!r} runs sim.integrator = 'rk4', not {integrator!r}; "
            "scipy's integrators run on the 'python' engine"
        )
    if engine == "auto":
        return "c" if integrator == "rk4" else "python"
    return "numba" if engine == "compiled" else engine


_FALLBACK_ANNOUNCED: list[str] = []


def _announce_fallback(reason: str) -> None:
    """Say once per process that the numba kernels run instead of the C engine, and why."""
    if not _FALLBACK_ANNOUNCED:
        import sys

        _FALLBACK_ANNOUNCED.append(reason)
        print(f"ddrobot: running on the numba kernels instead of the C engine ({reason})", file=sys.stderr,
              flush=True)  # fmt: skip


def engine_loop(plant: Plant, servo: ServoController, scenario: dict[str, Any]) -> Any:
    """The generated C loop of this plant and servo (:func:`ddrobot.engine.loop.c_loop`), built
    or taken from the cache; raises NoCompiler without a C compiler."""
    from ddrobot.engine.loop import c_loop

    key = ("engine", id(plant), id(servo))
    hit = _BUILT.get(key)
    if hit is not None and hit[0] is plant and hit[1] is servo:  # remembered plant and servo
        return hit[2]
    robot = scenario["robot"]
    label = robot.get("example") or str(robot.get("urdf") or "the bundled arm")
    loop = c_loop(fl.plant_kernel(plant), fl.servo_kernel(servo, plant.n), plant.n_states, label)
    _BUILT[key] = (plant, servo, loop)
    if len(_BUILT) > SAMPLED_KEPT:
        _BUILT.popitem(last=False)
    return loop


_EIGENVALUES: OrderedDict[tuple, np.ndarray] = OrderedDict()


def choose_substeps(
    sim: dict[str, Any], plant: Plant, dt: float, theta0: np.ndarray, generated: Any = None
) -> rk4_substeps.Choice:
    """The RK4 substeps of a run: ``sim.substeps`` = "auto" from the plant's eigenvalues at its
    initial state, or the fixed number checked against them (InputError naming the mode or the
    friction term it cannot integrate). ``generated`` (a C loop) evaluates the right-hand side
    fast; else :meth:`Plant.rhs`."""
    y0 = plant.initial_state(theta0)
    zero = np.zeros(plant.n)
    if generated is not None:  # remembered: a sweep's cases repeat plants
        key = (id(generated.lib), generated.plant_p.tobytes(), y0.tobytes())
        lam = _EIGENVALUES.get(key)
        if lam is None:
            lam = rk4_substeps.eigenvalues(lambda y: generated.rhs(y, zero), y0)
            _EIGENVALUES[key] = lam
            if len(_EIGENVALUES) > SAMPLED_KEPT:
                _EIGENVALUES.popitem(last=False)
    else:
        lam = rk4_substeps.eigenvalues(lambda y: plant.rhs(0.0, y, zero), y0)
    if sim["substeps"] == "auto":
        return rk4_substeps.choose(lam, dt, _eigenvalue_namer(plant))
    return rk4_substeps.check(lam, dt, int(sim["substeps"]), _eigenvalue_namer(plant))


def _eigenvalue_namer(plant: Plant) -> Any:
    """A description of an eigenvalue: the friction term of the motor it belongs to (a real one
    near −F_c / (ω_s J_rotor)), else the mode's frequency and damping."""
    fr = plant.params.friction

    def what(lam: complex) -> str:
        if fr is not None and abs(lam.imag) <= 1e-9 * abs(lam):
            coulomb = np.broadcast_to(fr.coulomb, (plant.n,))
            slopes = (coulomb / fr.smoothing + fr.viscous) / plant.rotor_inertia
            i = int(np.argmin(np.abs(np.log(np.abs(lam.real) / np.maximum(slopes, 1e-300)))))
            if 0.5 <= abs(lam.real) / slopes[i] <= 2.0:
                return (
                    f"the Coulomb friction's smoothing on motor {i + 1} (plant.friction: slope "
                    f"{coulomb[i]:g} N m / {fr.smoothing:g} rad/s over a rotor of "
                    f"{plant.rotor_inertia[i]:.3g} kg m², λ = {lam.real:.4g} /s)"
                )
        wn = abs(lam)
        if abs(lam.imag) > 1e-9 * wn:
            return f"a mode at {wn / (2 * np.pi):.4g} Hz (damping {-lam.real / wn:.3g})"
        return f"a real eigenvalue of {lam.real:.4g} /s"

    return what


@dataclass(frozen=True)
class LoopResult:
    """What a closed-loop run produced: per-signal logs (N, n), ticks done, the stop events (s)
    and the plant right-hand-side evaluations spent."""

    log: dict[str, np.ndarray]
    ticks: int
    diverged_at: float | None
    saturated_at: float | None
    rhs_evaluations: int


def run_compiled_loop(
    *,
    plant: Plant,
    servo: ServoController,
    encoder: Encoder,
    ref: Reference,
    dt: float,
    delay: int,
    rules: StopRules,
    progress: bool,
    substeps: int,
    generated: Any = None,
) -> LoopResult:
    """The closed loop in compiled code, RK4 with ``substeps``: the generated C loop
    (``generated``, from :func:`engine_loop`) or, without one, the numba kernels
    (:mod:`ddrobot.fast_loop`)."""
    n, n_ticks = plant.n, len(ref.t)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"sim.substeps: {substeps!r} is not allowed; a whole number ≥ 1")
    if servo.delay_samples not in (0, delay):
        raise InputError(
            f"controller.delay_samples: the servo accounts for {servo.delay_samples} periods of delay, the "
            f"loop has {delay}; they must agree (or the servo accounts for none)"
        )
    if generated is not None:
        pk, sk = generated.pk, generated.sk
    else:
        pk, sk = fl.plant_kernel(plant), fl.servo_kernel(servo, n)
    y = plant.initial_state(ref.theta[0])
    noise = fl.noise_stream(encoder, n_ticks, n)
    state = servo.reset(encoder.quantize(plant.rotor_angle(y), noise[0]))
    est = np.array(state.estimator.buffer, dtype=float, order="C")
    dob = np.zeros((n, 3)) if state.motion.dob is None else np.array(state.motion.dob.buffer, order="C")
    signals = np.zeros((5, n))
    signals[0] = state.motion.v_prev
    pending = np.zeros((2, delay + 1, n))
    log = np.full((len(fl.LOGGED), n_ticks, n), np.nan)
    saturated = np.zeros((n_ticks, n), dtype=bool)
    refs = np.ascontiguousarray(np.stack([ref.theta, ref.dtheta, ref.ddtheta]), dtype=float)
    sensor = np.concatenate([[float(encoder.noise_counts)], encoder.counts(n)])
    stops = np.array([rules.max_velocity, rules.max_twist, float(rules.stop_on_saturation)])
    bar = _progress(n_ticks, progress)
    k, status, event = 0, kernels.CONTINUE, 0.0
    run_ticks = kernels.run_ticks if generated is None else generated.run_ticks
    while status == kernels.CONTINUE:
        done, status, event = run_ticks(
            k, min(k + fl.CHUNK, n_ticks), dt, substeps, delay, servo.delay_samples, pk, sk, sensor, noise,
            refs, y, est, dob,
            signals, pending, stops, log, saturated,
        )  # fmt: skip
        k += done
        if bar is not None:
            bar.update(done)
    if bar is not None:
        bar.close()
    logs = {name: log[i] for i, name in enumerate(fl.LOGGED)}
    logs["saturated"] = saturated
    return LoopResult(
        logs,
        k,
        event if status == kernels.DIVERGED else None,
        event if status == kernels.SATURATED else None,
        4 * substeps * max(k - 1, 0),
    )


def _run_loop(
    *,
    plant: Plant,
    servo: ServoController,
    encoder: Encoder,
    stepper: Stepper,
    ref: Reference,
    dt: float,
    delay: int,
    rules: StopRules,
    progress: bool,
) -> LoopResult:
    """The readable loop: ``ServoController.step`` and ``Plant.rhs`` under a :class:`Stepper`."""
    n, n_ticks = plant.n, len(ref.t)
    log = {name: np.full((n_ticks, n), np.nan) for name in MOTOR_SIGNALS}
    log["saturated"] = np.zeros((n_ticks, n), dtype=bool)
    y = plant.initial_state(ref.theta[0])
    rng = encoder.rng()
    theta_enc = encoder.read(plant.rotor_angle(y), rng)
    state = servo.reset(theta_enc)  # the estimators start from the first reading (docs/controller.md)
    pending: deque[np.ndarray] = deque(np.zeros(n) for _ in range(delay))
    bar = _progress(n_ticks, progress)
    accel = slice(3 * n, 4 * n) if plant.flex is not None else slice(n, 2 * n)
    diverged_at = saturated_at = None
    k = 0
    for k in range(n_ticks):
        t = k * dt
        if k > 0:
            theta_enc = encoder.read(plant.rotor_angle(y), rng)
        out = servo.step(state, theta_enc, ref.theta[k], ref.dtheta[k], ref.ddtheta[k])
        pending.append(out.tau)
        tau = plant.limit(pending.popleft())
        vel = out.velocity
        for name, value in (
            ("theta_rotor", plant.rotor_angle(y)), ("dtheta_rotor", plant.rotor_velocity(y)),
            ("theta_link", plant.link_angle(y)), ("dtheta_link", plant.link_velocity(y)),
            ("theta_encoder", theta_enc), ("velocity_raw", vel.raw), ("velocity_filtered", vel.filtered),
            ("velocity_observed", vel.observed), ("velocity_synthetic", vel.synthetic),
            ("velocity_notch", vel.notch), ("velocity_feedback", vel.feedback), ("v", out.v),
            ("d_hat", out.d_hat), ("tau", out.tau), ("tau_applied", plant.applied_torque(y, tau)),
            ("saturated", out.saturated), ("ddtheta_link", plant.rhs(t, y, tau)[accel]),
        ):  # fmt: skip
            log[name][k] = value
        if bar is not None and k % 100 == 0:
            bar.update(min(100, n_ticks - bar.n))
        if k == n_ticks - 1:
            break
        if rules.stop_on_saturation and np.any(out.saturated):
            saturated_at = t
            break
        try:
            y = stepper.step(t, y, tau, dt)
        except IntegrationError:
            diverged_at = t + dt
            break
        twist = plant.rotor_angle(y) - plant.link_angle(y)
        if (
            not np.all(np.isfinite(y))
            or np.max(np.abs(plant.rotor_velocity(y))) > rules.max_velocity
            or np.max(np.abs(twist)) > rules.max_twist
        ):
            diverged_at = t + dt
            break
    if bar is not None:
        bar.close()
    return LoopResult(log, k + 1, diverged_at, saturated_at, stepper.evaluations)


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="tick", desc="simulate", leave=False)


def _timeseries(
    log: dict[str, np.ndarray], ref: Reference, command: Reference, plant: Plant, n: int, frame: bool = True
) -> tuple[pd.DataFrame | None, dict[str, np.ndarray]]:
    """The time series (one row per tick, per-motor columns ``name.m1`` …; None unless ``frame``)
    and the same signals as arrays ((N,) or (N, n)) for the metrics. ``ref`` is the move's (link)
    reference, ``command`` the rotor reference the controller tracked (with compliance feedforward)."""
    log = {k: v[:n] for k, v in log.items()}
    log["theta_ref"], log["dtheta_ref"], log["ddtheta_ref"] = ref.theta[:n], ref.dtheta[:n], ref.ddtheta[:n]
    log["theta_ref_rotor"] = command.theta[:n]
    log["twist"] = log["theta_rotor"] - log["theta_link"]
    model = plant.model
    finite = np.all(np.isfinite(log["theta_link"]), axis=1)
    tool = np.full((n, 3), np.nan)
    tool[finite] = tool_positions(model, log["theta_link"][finite])
    tool_ref = ref.tool_position[:n]
    scalars = {
        "t": ref.t[:n],
        "tool_x": tool[:, 0], "tool_y": tool[:, 1], "tool_z": tool[:, 2],
        "tool_ref_x": tool_ref[:, 0], "tool_ref_y": tool_ref[:, 1], "tool_ref_z": tool_ref[:, 2],
        "tool_error": np.linalg.norm(tool - tool_ref, axis=1),
        "tool_distance": np.linalg.norm(tool - ref.tool_position[-1], axis=1),
    }  # fmt: skip
    if ref.wafer_position is not None:  # the radial arm: the wafer's planar motion, analytically
        arm = list(model.arm_motors)
        wafer, wafer_vel, wafer_acc = wafer_motion(
            model.arm, log["theta_link"][:, arm], log["dtheta_link"][:, arm], log["ddtheta_link"][:, arm]
        )
        scalars |= {
            "wafer_x": wafer[:, 0], "wafer_y": wafer[:, 1],
            "wafer_ref_x": ref.wafer_position[:n, 0], "wafer_ref_y": ref.wafer_position[:n, 1],
            "wafer_vx": wafer_vel[:, 0], "wafer_vy": wafer_vel[:, 1],
            "wafer_ax": wafer_acc[:, 0], "wafer_ay": wafer_acc[:, 1],
            "wafer_acc": np.linalg.norm(wafer_acc, axis=1),
            "wafer_error": np.linalg.norm(wafer - ref.wafer_position[:n], axis=1),
            "wafer_distance": np.linalg.norm(wafer - ref.wafer_position[-1], axis=1),
        }  # fmt: skip
    arrays = {**{name: log[name] for name in MOTOR_SIGNALS}, **scalars}
    if not frame:
        return None, arrays
    columns: dict[str, np.ndarray] = {"t": scalars["t"]}
    for name in MOTOR_SIGNALS:
        for i in range(plant.n):
            columns[f"{name}.m{i + 1}"] = log[name][:, i]
    columns.update({k: v for k, v in scalars.items() if k != "t"})
    import pandas as pd  # here: a sweep's worker keeps no time series and need not import pandas

    return pd.DataFrame(columns, copy=False), arrays


COMPILE_NOTICE_S = 2.0  # s: a kernel load slower than this is a compile, and says so on stderr
COMPILE_ESTIMATE_S = 30  # s: a first compile (an empty numba cache): 20-25 s on a 2-core machine here


def compile_kernels(announce: bool = True, engine: str = "numba") -> float:
    """Compile (or load from numba's on-disk cache) the numba kernels a run needs; returns the
    seconds taken.

    ``engine`` "numba": the whole loop's kernels (a short run on them). "c" (or "python"): only
    those every engine's run calls, the dynamics check of :func:`~ddrobot.fast_dynamics.tree_of`
    and the forward kinematics of the tool frame, on the bundled arm (the same signatures as any
    robot's). Call once in a parent process before starting workers, so they find the cache warm.
    A compile (an empty or stale cache) is never silent: after ``COMPILE_NOTICE_S`` one line on
    stderr says what is happening, and a second one how long it took (``announce=False``:
    neither, and no thread is started, as a fork server needs).
    """
    import sys
    import threading

    from ddrobot import scenario as sc

    announced = threading.Event()
    whole = engine == "numba"

    def notice() -> None:
        announced.set()
        what = "the loop's kernels" if whole else "the kernels every run uses (dynamics check, kinematics)"
        estimate = COMPILE_ESTIMATE_S if whole else COMPILE_ESTIMATE_S // 3
        print(f"ddrobot: compiling {what}, once (numba caches them), about {estimate} s", file=sys.stderr,
              flush=True)  # fmt: skip

    timer = threading.Timer(COMPILE_NOTICE_S, notice) if announce else None
    t0 = time.perf_counter()
    if timer is not None:
        timer.daemon = True
        timer.start()
    try:
        if whole:
            simulate(sc.resolve(sc.load(), {"trajectory.duration_s": 0.5, "trajectory.settle_s": 0.0,
                                            "sim.engine": "numba"}))  # fmt: skip
        else:
            from ddrobot.fast_dynamics import tree_of

            model = RobotModel.from_urdf()
            tree_of(model)
            tool_positions(model, model.neutral()[None, :])
    finally:
        if timer is not None:
            timer.cancel()
            timer.join()
    seconds = time.perf_counter() - t0
    if announced.is_set():
        print(f"ddrobot: kernels compiled in {seconds:.0f} s", file=sys.stderr, flush=True)
    return seconds
