"""The allowed range of every scenario key: one check of a resolved scenario before anything runs.

:func:`ddrobot.scenario.resolve` calls :func:`check` last, so a scenario from the command line, a
sweep case or a notebook is refused with one :class:`~ddrobot.errors.InputError` naming the key,
the value and what is allowed (``KEY: VALUE is not allowed; ALLOWED``) before a model is built or
a tick simulated. The blocks (``controllers``, ``Plant``, ``Encoder``, the trajectory classes) keep
their own checks for Python users; these ranges are the same or tighter, never looser.

Rules beyond the per-key ranges of :data:`RANGES`:

* frequencies that the servo discretizes or samples are below the Nyquist frequency
  ``controller.rate_hz / 2`` (:data:`BELOW_NYQUIST`);
* a run lasts 1 to :data:`MAX_TICKS` servo periods, and the computation delay is shorter than the run;
* the wafer's path (``trajectory`` radii, every step of a sequence) stays inside the arm's
  workspace, which :func:`scenario_robot` reads from ``robot.urdf``, and so does the mid-stroke radius
  where the flexible modes are set;
* an encoder with noise has counts, a flexible drive has rotors, a payload with mass has inertia;
* the robot can be simulated (:func:`ddrobot.defaults.check_simulable`): no torque limit below the
  gravity load of the move, and (a robot other than the bundled arm) no flexible mode at or above
  the Nyquist frequency;
* the move's reference keeps every joint inside the URDF's position, velocity and effort limits
  (:func:`ddrobot.references.check_limits`).
"""

from __future__ import annotations

import json
import math
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot.errors import InputError
from ddrobot.kinematics import MID_STROKE_RADIUS

__all__ = [
    "BELOW_NYQUIST",
    "MAX_DELAY",
    "MAX_SUBSTEPS",
    "MAX_TICKS",
    "MIN_RTOL",
    "PER_MOTOR",
    "RADII",
    "READINGS",
    "RANGES",
    "Range",
    "allowed",
    "scenario_robot",
    "check",
    "check_number",
    "check_value",
]

MAX_TICKS = 1_000_000  # servo periods of one run (500 s at 2 kHz; about 1 GB of logs)
MAX_SUBSTEPS = 1000  # RK4 steps per servo period (2 match ode:dop853 within 1e-8 m)
MAX_DELAY = 100  # servo periods of computation delay (the analysis's loop matrix grows with it)
MIN_RTOL = 1e-13  # below it scipy clamps rtol to 100 machine epsilons


@dataclass(frozen=True)
class Range:
    """An interval of a number (or of each value of a per-motor list), with its unit.

    ``low``/``high`` are None for no bound; ``low_open``/``high_open`` make a bound strict.
    ``whole``: a whole number. ``note`` is said after the range, e.g. "0 = off".
    """

    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = True
    whole: bool = False
    note: str = ""

    def contains(self, value: float) -> bool:
        """True when ``value`` is a finite number inside the range."""
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return False
        if self.whole and int(value) != value:
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def text(self, each: bool = False, high_note: str = "") -> str:
        """The range in words, e.g. "> 0 and < 1000 Hz (the Nyquist frequency ...)"."""
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.low_open else '≥'} {self.low:g}")
        if self.high is not None:
            parts.append(f"{'<' if self.high_open else '≤'} {self.high:g}")
        bound = " and ".join(parts) if parts else "finite"
        kind = "a whole number " if self.whole else ""
        unit = f" {self.unit}" if self.unit else ""
        notes = "; ".join(n for n in (high_note, self.note) if n)
        return f"{'each ' if each else ''}{kind}{bound}{unit}" + (f" ({notes})" if notes else "")


def _pos(unit: str, note: str = "") -> Range:
    return Range(unit, low=0.0, low_open=True, note=note)


def _nonneg(unit: str, note: str = "") -> Range:
    return Range(unit, low=0.0, note=note)


# Every numeric key of DEFAULTS (ddrobot.scenario) and of the radial/rotational trajectory.
# Keys in BELOW_NYQUIST get the upper bound controller.rate_hz / 2 on top of these.
RANGES: dict[str, Range] = {
    "robot.rotor_inertia": _nonneg("kg m² (kg on a prismatic axis)", "> 0 with plant.flex.enabled"),
    "plant.mass_scale": _pos("", "factor on the URDF's link masses and inertias"),
    "plant.payload.mass": _nonneg("kg", "0 = empty end effector"),
    "plant.payload.inertia": _nonneg("kg m²", "> 0 when plant.payload.mass > 0"),
    "plant.payload.offset": Range("m", note="along the end effector, either sign"),
    "plant.flex.frequency_hz": _pos("Hz"),
    "plant.flex.damping": Range("", low=0.0, high=1.0, note="damping ratio; 0 = undamped"),
    "plant.flex.stiffness": _pos("N m/rad", "[] = derived from frequency_hz"),
    "plant.flex.distal_fraction": Range("", low=0.0, high=1.0, low_open=True, high_open=False,
                                        note="share of the end effector beyond the distal spring"),
    "plant.friction.coulomb": _nonneg("N m", "0 = off"),
    "plant.friction.viscous": _nonneg("N m s/rad", "0 = off"),
    "plant.friction.smoothing": _pos("rad/s"),
    "plant.ripple.amplitude": _nonneg("N m", "0 = off"),
    "plant.ripple.cycles_per_rev": _pos("per motor revolution"),
    "plant.ripple.cycles_per_m": _pos("per metre of a linear motor"),
    "plant.disturbance.load_torque": Range("N m", note="either sign; 0 = off"),
    "plant.disturbance.start_s": _nonneg("s"),
    "plant.disturbance.sine_amplitude": Range("N m", note="either sign; 0 = off"),
    "plant.disturbance.sine_frequency_hz": _nonneg("Hz"),
    "plant.torque_limit": _pos("N m"),
    "plant.current_loop_lag_s": _nonneg("s", "0 = ideal current loop"),
    "plant.wafer_friction": _nonneg("", "μ between wafer and end effector"),
    "sensor.counts_per_rev": Range("", low=0.0, whole=True, note="0 = ideal, unquantized encoders"),
    "sensor.counts_per_m": Range("", low=1.0, whole=True, note="linear encoders"),
    "sensor.noise_counts": _nonneg("counts", "0 = no noise"),
    "sensor.seed": Range("", low=0.0, whole=True),
    "controller.rate_hz": _pos("Hz"),
    "controller.delay_samples": Range(
        "servo periods", low=0.0, high=MAX_DELAY, high_open=False, whole=True, note="0 = none"
    ),  # fmt: skip
    "controller.model.payload_mass": _nonneg("kg", "0 = the controller knows of no payload"),
    "controller.model.payload_inertia": _nonneg("kg m²", "> 0 when controller.model.payload_mass > 0"),
    "controller.model.mass_scale": _pos("", "factor on the URDF's link masses and inertias"),
    "controller.model.rotor_inertia": _nonneg("kg m²", "[] = robot.rotor_inertia"),
    "controller.pd.bandwidth_hz": _pos("Hz"),
    "controller.pd.damping": _pos("", "damping ratio"),
    "controller.dob.bandwidth_hz": _nonneg("Hz", "0 = off"),
    "controller.observer.bandwidth_hz": _pos("Hz"),
    "controller.observer.damping": _pos("", "damping ratio"),
    "controller.filter.cutoff_hz": _pos("Hz"),
    "controller.filter.damping": _pos("", "damping ratio"),
    "controller.notch.center_hz": _pos("Hz"),
    "controller.notch.width_hz": _pos("Hz", "-3 dB width"),
    "controller.notch.centers_hz": _pos("Hz", "one per motor; [] = every motor at center_hz"),
    "controller.notch.widths_hz": _pos("Hz", "-3 dB width, one per motor; [] = every motor at width_hz"),
    "controller.feedforward.compliance_s2": _nonneg("s²", "expected twist per unit acceleration; 0 = off"),
    "controller.feedforward.frequency_hz": _pos("Hz", "the controller's estimate of the interfering mode"),
    "controller.feedforward.distal_fraction": Range("", low=0.0, high=1.0, low_open=True, high_open=False,
                                                    note="as plant.flex.distal_fraction"),
    "trajectory.duration_s": _pos("s"),
    "trajectory.settle_s": _nonneg("s", "0 = end at the end of the move"),
    "trajectory.direction": Range("rad"),
    "trajectory.direction_start": Range("rad"),
    "trajectory.direction_end": Range("rad"),
    "trajectory.v_max": _pos("m/s or rad/s"),
    "trajectory.a_max": _pos("m/s² or rad/s²"),
    "trajectory.j_max": _pos("m/s³ or rad/s³"),
    "trajectory.shaper_hz": _pos("Hz", "the mode the input shaper cancels"),
    "trajectory.shaper_damping": Range("", low=0.0, high=1.0, note="the mode's damping ratio"),
    "trajectory.shaper_vibration": Range("", low=0.0, high=1.0, low_open=True,
                                         note="the EI shaper's tolerated residual vibration"),
    "trajectory.torque_limit": _pos("N m", "TOPP-RA's bound, one number or one per motor"),
    "metrics.settle_band_m": _pos("m", "the band of band_move_and_settle_time_s"),
    "metrics.slip_margin": Range("", low=0.0, high=1.0, note="required margin below μ g, a fraction"),
    "sim.substeps": Range("", low=1.0, high=MAX_SUBSTEPS, high_open=False, whole=True),
    "sim.rtol": Range("", low=MIN_RTOL, high=1.0, note="scipy's integrators"),
    "sim.atol": Range("", low=0.0, high=1.0, low_open=True, note="scipy's integrators"),
    "sim.max_velocity": _pos("rad/s"),
    "sim.max_twist": _pos("rad"),
}
# Where the spring of the interfering mode sits (plant.flex.reading, controller.feedforward.reading;
# ddrobot/flex.py): the drive's locked-rotor mode, or a distal mode the encoder sees.
READINGS = ("drive", "distal")
# Keys holding one value per motor (a list); every other key holds one number.
PER_MOTOR = (
    "robot.rotor_inertia", "plant.flex.stiffness", "plant.friction.coulomb", "plant.friction.viscous",
    "plant.ripple.amplitude", "plant.disturbance.load_torque", "plant.disturbance.sine_amplitude",
    "plant.torque_limit", "controller.feedforward.compliance_s2", "controller.model.rotor_inertia",
    "controller.notch.centers_hz", "controller.notch.widths_hz",
)  # fmt: skip
# Radii are checked against the workspace of the arm (see check_workspace), not a fixed range.
RADII = ("trajectory.r_start", "trajectory.r_end", "trajectory.radius")
# Frequencies the servo discretizes (bilinear transform) or samples: below rate_hz / 2.
BELOW_NYQUIST = (
    "controller.pd.bandwidth_hz",
    "controller.dob.bandwidth_hz",
    "controller.observer.bandwidth_hz",
    "controller.filter.cutoff_hz",
    "controller.notch.center_hz",
    "controller.notch.centers_hz",
    "plant.disturbance.sine_frequency_hz",
)


def _lookup(scenario: dict[str, Any], key: str) -> tuple[bool, Any]:
    node: Any = scenario
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def allowed(key: str, scenario: dict[str, Any]) -> Range:
    """The range of ``key`` in ``scenario`` (with the Nyquist bound of its servo rate)."""
    rng = RANGES[key]
    if key in BELOW_NYQUIST:
        rate = scenario["controller"]["rate_hz"]
        return Range(rng.unit, rng.low, 0.5 * rate, rng.low_open, True, rng.whole, rng.note)
    return rng


def _nyquist_note(key: str, scenario: dict[str, Any]) -> str:
    if key not in BELOW_NYQUIST:
        return ""
    rate = scenario["controller"]["rate_hz"]
    return f"the Nyquist frequency of controller.rate_hz = {rate:g} Hz"


def check_value(key: str, value: Any, scenario: dict[str, Any]) -> None:
    """InputError unless ``value`` (a number or a per-motor list) is inside the range of ``key``."""
    rng = allowed(key, scenario)
    values = value if isinstance(value, list) and key in PER_MOTOR else [value]
    if not all(rng.contains(v) for v in values):
        text = rng.text(each=isinstance(value, list), high_note=_nyquist_note(key, scenario))
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            text = f"finite and {text}"
        raise InputError(f"{key}: {value!r} is not allowed; {text}")


def check_number(name: str, value: Any, rng: Range) -> None:
    """InputError unless ``value`` is a finite number inside ``rng``; the message names ``name`` (a
    command-line flag such as ``--cutoff-hz``), the value and what is allowed."""
    if not rng.contains(value):
        text = rng.text()
        if isinstance(value, float) and not math.isfinite(value):
            text = f"finite and {text}"
        raise InputError(f"{name}: {value!r} is not allowed; {text}")


def check(scenario: dict[str, Any]) -> None:
    """Raise InputError for the first key of a resolved scenario outside its range (module docstring).

    Types and unknown keys were checked by :func:`ddrobot.scenario.resolve` before; this checks
    values, in the order of the scenario file.
    """
    check_value("controller.rate_hz", scenario["controller"]["rate_hz"], scenario)
    robot = scenario_robot(scenario)
    _check_controller_model(scenario, robot)
    _check_modes(scenario, robot)
    for key in RANGES:
        if key.startswith("trajectory."):
            continue  # the trajectory builder checks its own keys (they depend on its kind)
        present, value = _lookup(scenario, key)
        if present and not (key == "sim.substeps" and value == "auto"):
            check_value(key, value, scenario)
    _check_dependent(scenario)
    move = _check_trajectory(scenario, robot)
    _check_run(scenario, move)
    _check_reference(scenario, move, robot)
    _check_sim(scenario)


def _check_modes(s: dict[str, Any], robot: Any) -> None:
    """A robot on its own defaults (not the bundled arm, whose values are the paper's or the
    user's) has no flexible mode at or above the Nyquist frequency
    (:func:`ddrobot.defaults.check_simulable`); zero or negative rotors are left to
    :func:`_check_dependent`, which names them."""
    from ddrobot.defaults import check_simulable, is_bundled

    rotor = s["robot"]["rotor_inertia"]
    numbers = all(isinstance(v, int | float) and math.isfinite(v) for v in rotor)
    if not is_bundled(robot) and s["plant"]["flex"]["enabled"] and numbers and all(j > 0 for j in rotor):
        check_simulable(s, robot)


def _check_dependent(s: dict[str, Any]) -> None:
    """Rules that tie two keys together."""
    p, sensor = s["plant"], s["sensor"]
    if p["flex"]["enabled"] and not all(j > 0 for j in s["robot"]["rotor_inertia"]):
        raise InputError(
            f"robot.rotor_inertia: {s['robot']['rotor_inertia']!r} is not allowed; each > 0 kg m² "
            "with plant.flex.enabled (a flexible drive needs rotors)"
        )
    stiffness, motors = p["flex"]["stiffness"], len(s["robot"]["rotor_inertia"])
    if stiffness and len(stiffness) != motors:
        raise InputError(
            f"plant.flex.stiffness: {stiffness!r} is not allowed; [] or {motors} values (one per motor)"
        )
    for key in ("plant.flex.reading", "controller.feedforward.reading"):
        if _lookup(s, key)[1] not in READINGS:
            raise InputError(
                f"{key}: {_lookup(s, key)[1]!r} is not allowed; use one of {', '.join(READINGS)}"
            )
    ff = s["controller"]["feedforward"]
    if len(ff["compliance_s2"]) != motors:
        raise InputError(
            f"controller.feedforward.compliance_s2: {ff['compliance_s2']!r} is not allowed; {motors} values "
            "(one per motor) or one number for all"
        )
    if ff["from_model"] and any(ff["compliance_s2"]):
        raise InputError(
            f"controller.feedforward.compliance_s2: {ff['compliance_s2']!r} is not allowed with "
            "controller.feedforward.from_model = true; give the compliance or have it computed, not both"
        )
    for mass_key, inertia_key in (
        ("plant.payload.mass", "plant.payload.inertia"),
        ("controller.model.payload_mass", "controller.model.payload_inertia"),
    ):
        mass, inertia = _lookup(s, mass_key)[1], _lookup(s, inertia_key)[1]
        if mass > 0 and not inertia > 0:
            raise InputError(
                f"{inertia_key}: {inertia!r} is not allowed; > 0 kg m² when {mass_key} = {mass:g} kg "
                "(a payload with mass has inertia)"
            )
    if sensor["noise_counts"] > 0 and sensor["counts_per_rev"] == 0:
        raise InputError(
            f"sensor.noise_counts: {sensor['noise_counts']!r} is not allowed; 0 when "
            "sensor.counts_per_rev = 0 (the noise is in counts; an ideal encoder has none)"
        )


def _check_trajectory(s: dict[str, Any], robot: Any) -> Any:
    """The move of ``trajectory`` (built, so its own checks run), its radii inside the workspace."""
    from ddrobot.moves import RadialRobotMove, build_robot_move

    traj = s["trajectory"]
    settle = traj.get("settle_s", 0.0)
    check_value("trajectory.settle_s", settle, s)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")  # extreme s-curve limits overflow; the run-length check says so
        move = build_robot_move(traj)
    if not isinstance(move, RadialRobotMove):
        return move
    move.check_robot(robot)
    lo, hi = robot.arm.reach
    for key, r in _radii(move.move):
        if not lo < r < hi:
            raise InputError(
                f"{key}: r = {r:g} m is not allowed; it is outside the workspace, {lo:.4g} < r < {hi:.4g} m "
                "for the arm of robot.urdf"
            )
    return move


def _radii(move: Any) -> list[tuple[str, float]]:
    """(key, radius) of every pose the wafer's path passes through at the end of a step."""
    kind = move.kind
    if kind in ("radial", "step"):
        return [("trajectory.r_start", move.r_start), ("trajectory.r_end", move.r_end)]
    if kind == "rotational":
        return [("trajectory.radius", move.start.radius)]
    out = [("trajectory.r_start", move.start.radius)]
    for i, step in enumerate(move.moves):
        name = {"radial": "r_end", "rotational": "radius"}.get(step.kind)
        if name is not None:
            out.append((f"trajectory.sequence[{i}].{name}", step.end.radius))
    return out


_PASSED_REFERENCES: OrderedDict[tuple[Any, ...], Any] = OrderedDict()  # key -> the robot (kept alive)
PASSED_REFERENCES_KEPT = 256  # the last references that passed: a sweep or tuning repeats them


def _check_reference(s: dict[str, Any], move: Any, robot: Any) -> None:
    """The reference inside the URDF's joint limits (:func:`ddrobot.references.check_limits`).

    A pure check of the robot (an immutable, cached model), the trajectory table and the servo
    rate: one that passed is remembered, so the cases of a sweep or the trials of a tuning that
    share a move pay it once per process.
    """
    from ddrobot.defaults import check_simulable
    from ddrobot.references import check_limits

    rate = s["controller"]["rate_hz"]
    key = (id(robot), json.dumps(s["trajectory"], sort_keys=True, default=str), rate,
           tuple(s["plant"]["torque_limit"]))  # fmt: skip
    if _PASSED_REFERENCES.get(key) is robot:
        _PASSED_REFERENCES.move_to_end(key)
        return
    t = np.arange(int(round(move.duration * rate)) + 1) / rate
    reference = move.sample(t, robot)
    check_limits(reference, robot)
    check_simulable(s, robot, reference, modes=False)
    _PASSED_REFERENCES[key] = robot
    if len(_PASSED_REFERENCES) > PASSED_REFERENCES_KEPT:
        _PASSED_REFERENCES.popitem(last=False)


def _check_run(s: dict[str, Any], move: Any) -> None:
    """1 to MAX_TICKS servo periods; a computation delay shorter than the run."""
    rate = s["controller"]["rate_hz"]
    settle = s["trajectory"].get("settle_s", 0.0)
    total = move.duration + settle
    periods = total * rate
    if not (0.5 <= periods <= MAX_TICKS - 1):  # NaN fails too
        raise InputError(
            f"trajectory: a run of {total:.6g} s (the move's {move.duration:.6g} s + settle_s "
            f"{settle:g} s) is not allowed; it must last 1 to {MAX_TICKS:,} servo periods "
            f"({1 / rate:.3g} to {(MAX_TICKS - 1) / rate:.6g} s at controller.rate_hz = {rate:g} Hz)"
        )
    ticks = int(round(periods)) + 1
    delay = s["controller"]["delay_samples"]
    if delay >= ticks:
        raise InputError(
            f"controller.delay_samples: {delay!r} is not allowed; fewer than the run's {ticks} servo periods"
        )


def _check_sim(s: dict[str, Any]) -> None:
    from ddrobot.integrate import INTEGRATORS

    sim = s["sim"]
    if sim["integrator"] not in INTEGRATORS:
        raise InputError(
            f"sim.integrator: {sim['integrator']!r} is not allowed; use one of {', '.join(INTEGRATORS)}"
        )
    engines = ("auto", "c", "numba", "compiled", "python")  # ddrobot.simulation.ENGINES
    if sim["engine"] not in engines:
        raise InputError(f"sim.engine: {sim['engine']!r} is not allowed; use one of {', '.join(engines)}")
    if sim["engine"] in ("c", "numba", "compiled") and sim["integrator"] != "rk4":
        raise InputError(
            f"sim.engine: {sim['engine']!r} is not allowed with sim.integrator = {sim['integrator']!r}; "
            "it runs 'rk4' (scipy's integrators run on the 'python' engine)"
        )
    implementation = s["controller"].get("implementation", "python")
    if implementation not in ("python", "c", "c-single"):  # ddrobot.export.IMPLEMENTATIONS
        raise InputError(
            f"controller.implementation: {implementation!r} is not allowed; use one of python, c, c-single"
        )
    if implementation != "python" and sim["engine"] in ("c", "numba", "compiled"):
        raise InputError(
            f"controller.implementation: {implementation!r} is not allowed with sim.engine = "
            f"{sim['engine']!r}; the exported C servo runs on the 'python' loop (sim.engine = auto or python)"
        )


def _check_controller_model(s: dict[str, Any], robot: Any) -> None:
    """``controller.model.urdf`` (an identified model) loads and is of the plant's robot: the same
    motors, in the same order. Its faults are blamed on that key, the one the user set, never on a
    key derived from it (its rotors default to ``robot.rotor_inertia``)."""
    from ddrobot.model import RobotModel
    from ddrobot.robots import robot_model_args

    urdf = s["controller"]["model"]["urdf"]
    if not urdf:
        return
    try:
        model = RobotModel.from_urdf(urdf, **robot_model_args(s))
    except InputError as exc:
        text = str(exc)
        for prefix in (f"{urdf}: ", "urdf: "):
            text = text.removeprefix(prefix)
        raise InputError(f"controller.model.urdf: {urdf!r} is not allowed; {text}") from None
    if model.motor_names != robot.motor_names or model.joint_kinds != robot.joint_kinds:
        raise InputError(
            f"controller.model.urdf: {urdf!r} is not allowed; it has {model.nq} motors "
            f"({', '.join(model.motor_names)}) and robot.urdf's robot {robot.nq} "
            f"({', '.join(robot.motor_names)}): the controller's model must be of the plant's robot"
        )


def scenario_robot(s: dict[str, Any]) -> Any:
    """The plant's robot as built (:class:`ddrobot.model.RobotModel`) of a scenario's robot table.

    InputError if the file is missing or not a valid URDF, or (the radial arm) its workspace misses
    the mid-stroke radius (0.45 m) where the flexible modes are set.
    """
    from ddrobot.model import RobotModel
    from ddrobot.robots import robot_model_args

    urdf = s["robot"]["urdf"]
    p = Path(urdf)
    if not p.is_file():
        raise InputError(f"robot.urdf: file {urdf!r} does not exist")
    try:
        model = RobotModel.from_urdf(p, rotor_inertia=s["robot"]["rotor_inertia"], **robot_model_args(s))
    except InputError as exc:
        raise InputError(exc.args[0] if str(exc).startswith("robot.") else f"robot.urdf: {exc}") from None
    if model.is_radial_arm:
        lo, hi = model.arm.reach
        if not lo < MID_STROKE_RADIUS < hi:
            raise InputError(
                f"robot.urdf: {urdf!r} is not allowed; its workspace {lo:.4g} < r < {hi:.4g} m must include "
                f"the mid-stroke r = {MID_STROKE_RADIUS} m where the flexible modes are set"
            )
    return model
