"""Scenarios: one TOML file, overridable by ``--set section.key=value``
(experiments/paper_radial_move.toml documents every key).

A scenario is plain nested data (dicts, lists, numbers, strings), so it can be saved with every
result, hashed, copied and sent to a worker. Frequencies are in Hz here (``*_hz``); the Python
API of the blocks takes rad/s. Per-motor values (:data:`ddrobot.ranges.PER_MOTOR`) are lists with
one value per motor of the robot, in the order of its joints; a single number (or a one-element
list) is broadcast to every motor. The motor count comes from the URDF: per-motor keys are sized
after it is known. A per-motor default that differs between motors (the Table I rotor inertias,
the torque limits) is the bundled arm's; on another robot it is the robot's own
(:func:`robot_defaults`). On a prismatic axis a per-motor value in N m reads N, one in rad reads m.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from controllers import FEEDBACK_VARIANTS
from ddrobot import ranges
from ddrobot.errors import InputError
from ddrobot.urdf_io import BUNDLED_URDF

__all__ = [
    "DEFAULTS",
    "EXPERIMENTS",
    "PAPER_SCENARIO",
    "RADIAL_DEFAULTS",
    "get",
    "load",
    "parse_override",
    "read_toml",
    "resolve",
    "scenario_hash",
    "to_toml",
]

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
PAPER_SCENARIO = EXPERIMENTS / "paper_radial_move.toml"


# The defaults are the paper's experiment as docs/plant.md, experiments/paper_radial_move.toml read it.
DEFAULTS: dict[str, Any] = {
    "robot": {
        "urdf": "",  # "" = the bundled wafer handler (or robot.example's)
        "example": "",  # a robot of example-robot-data by name ("ur5", "panda", ...; ddrobot.examples)
        "drive": "",  # "joint" (a motor per joint) or "absolute" (belt arm); "" = by the URDF
        "tool_frame": "",  # the frame the tool metrics follow; "" = the wafer, else the arm's tip
        "locked_joints": [],  # joint names held fixed (default: an example's gripper fingers)
        "rotor_inertia": [1.34e-3, 1.74e-3],  # kg m² (kg on a prismatic axis), Table I
    },
    "plant": {
        "mass_scale": 1.0,  # the truth: Table I links as they are
        # kg, kg m², m; replaces the URDF's wafer link unless use_urdf (then the URDF's own is kept)
        "payload": {"mass": 0.058, "inertia": 0.29e-3, "offset": 0.0, "use_urdf": False},
        # the springs are the drive's as built (the URDF's wafer, mass_scale 1): a payload moves the
        # modes; reading: "drive" (locked-rotor mode) or "distal" (lowest mode the encoder sees:
        # the wafer and distal_fraction of the end effector on a spring beyond a stiff drive)
        "flex": {"enabled": True, "frequency_hz": 22.0, "damping": 0.02, "stiffness": [], "reading": "drive",
                 "distal_fraction": 0.24},
        "friction": {"coulomb": [0.3, 0.3], "viscous": [0.05, 0.05], "smoothing": 0.05},
        # cycles per revolution of a rotary motor, per metre of a linear one (prismatic axes)
        "ripple": {"amplitude": [0.05, 0.05], "cycles_per_rev": 36.0, "cycles_per_m": 200.0},
        "disturbance": {
            "load_torque": [0.0, 0.0],
            "start_s": 0.0,
            "sine_amplitude": [0.0, 0.0],
            "sine_frequency_hz": 0.0,
        },
        "torque_limit": [30.0, 30.0],  # N m per motor, ASSUMED drive peak torque
        "current_loop_lag_s": 0.0,  # first-order current loop time constant (0 = ideal)
        "wafer_friction": 0.3,  # μ between wafer and end effector (slip above μ g)
    },
    # counts_per_m: the linear encoders of prismatic axes; counts_per_rev = 0: every encoder ideal
    "sensor": {"counts_per_rev": 262144, "noise_counts": 0.5, "seed": 1, "counts_per_m": 10000000},
    "controller": {
        "rate_hz": 2000.0,
        "feedback": "model-correction",
        "implementation": "python",  # the servo in the loop: python, or the exported C ("c", "c-single")
        "delay_samples": 0,
        # urdf: the controller's own model ("" = robot.urdf; an identified one: ddrobot identify);
        # rotor_inertia: its rotors ([] = robot.rotor_inertia)
        "model": {"payload_mass": 0.0, "payload_inertia": 0.0, "mass_scale": 0.85, "urdf": "",
                  "rotor_inertia": []},
        "pd": {"bandwidth_hz": 8.0, "damping": 1.0},
        "dob": {"bandwidth_hz": 5.0},
        # delay_aligned: the observers get the v of the torque the plant receives (a drive knows its
        # computation delay); false: the v of the last command, as if the delay were unknown
        "observer": {"bandwidth_hz": 40.0, "damping": 0.7, "delay_aligned": True},
        # on_reference: the reference velocity θ̇r through the same low-pass F as the measured one,
        # for the loops whose feedback is filtered (conventional, notch; a no-op for the others)
        "filter": {"cutoff_hz": 20.0, "damping": 0.7, "on_reference": False},
        # at the motor-side resonance; centers_hz/widths_hz: one per motor ([] = every motor at
        # center_hz/width_hz; a robot other than the bundled arm: each motor's own, ddrobot.defaults)
        "notch": {"center_hz": 330.0, "width_hz": 150.0, "centers_hz": [], "widths_hz": []},
        # compliance feedforward θr + C θ̈r on the rotor reference: C per motor (s², 0 = off), or
        # from the controller's model with a spring set by its estimate of the mode (frequency_hz)
        # where it reads the spring (reading, as plant.flex.reading)
        "feedforward": {"compliance_s2": [0.0, 0.0], "from_model": False, "frequency_hz": 22.0,
                        "reading": "drive", "distal_fraction": 0.24},
    },
    "trajectory": {
        "kind": "radial",
        "profile": "minimum-jerk",
        "duration_s": 1.0,
        "settle_s": 0.5,
    },
    # the throughput figures (docs/results.md, docs/throughput.md): the band of
    # band_move_and_settle_time_s (m) and the margin below μ g that slip_margin_ok asks (a fraction)
    "metrics": {"settle_band_m": 10e-6, "slip_margin": 0.02},
    "sim": {
        "integrator": "rk4",  # fixed-step RK4; scipy's methods (e.g. "ode:dop853") are the references
        "substeps": "auto",  # RK4 steps per servo period: "auto" (from the plant, docs/plant.md) or a number
        "engine": "auto",  # the generated C loop for rk4 (numba without a C compiler), else the python loop
        "rtol": 1e-6,
        "atol": 1e-8,
        "max_velocity": 100.0,  # rad/s: a faster rotor means the loop diverged
        "max_twist": 0.5,  # rad: a larger spring twist means the loop diverged
        "stop_on_saturation": False,  # end the run at the first clipped torque (searches)
    },
}
RADIAL_DEFAULTS = {"r_start": 0.2, "r_end": 0.7, "direction": 0.0}
FREE_FORM = {("trajectory",)}  # tables whose keys the trajectory builder checks


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    return "a table"


def _check(default: Any, value: Any, key: str) -> Any:
    """``value`` converted to the type of ``default``, or an InputError naming ``key``."""
    if key == "sim.substeps":
        if value == "auto" or (isinstance(value, int) and not isinstance(value, bool)):
            return value
        if isinstance(value, float) and math.isfinite(value) and int(value) == value:
            return int(value)
        raise InputError(f'{key}: {value!r} is not allowed; "auto" or a whole number of RK4 steps per period')
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise InputError(f"{key}: {value!r} is not allowed; it is a table")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{key}: {value!r} is not allowed; true or false")
        return value
    if isinstance(default, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{key}: {value!r} is not allowed; it must be {_kind(default)}")
        if (
            isinstance(default, int)
            and not isinstance(default, bool)
            and not (math.isfinite(value) and int(value) == value)
        ):
            raise InputError(f"{key}: {value!r} is not allowed; it must be a whole number")
        return type(default)(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InputError(f"{key}: {value!r} is not allowed; it must be a string")
        return value
    if key == "robot.locked_joints":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise InputError(f"{key}: {value!r} is not allowed; a list of joint names")
        return list(value)
    if isinstance(default, list):
        per_motor = bool(default) or key in ranges.PER_MOTOR
        if isinstance(value, int | float) and not isinstance(value, bool) and per_motor:
            return [float(value)]  # one for every motor (sized once the robot is known)
        if not isinstance(value, list) or any(
            isinstance(v, bool) or not isinstance(v, int | float) for v in value
        ):
            raise InputError(f"{key}: {value!r} is not allowed; it must be a list of numbers")
        if default and not value:
            raise InputError(f"{key}: [] is not allowed; one value per motor or one for all")
        return [float(v) for v in value]
    raise AssertionError(key)


def _merge(base: dict[str, Any], update: dict[str, Any], path: tuple[str, ...]) -> None:
    for k, v in update.items():
        key = ".".join((*path, k))
        if path in FREE_FORM:
            base[k] = v
            continue
        if k not in base:
            allowed = ", ".join(sorted(base))
            raise InputError(f"{key}: unknown key; allowed in [{'.'.join(path) or 'top level'}]: {allowed}")
        if isinstance(base[k], dict):
            _merge(base[k], _check(base[k], v, key), (*path, k))
        else:
            base[k] = _check(base[k], v, key)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``section.key=value`` → (key path, value); the value is read as TOML, else as a string."""
    if "=" not in text:
        raise InputError(f"--set: {text!r} is not allowed; use section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise InputError(f"--set: {text!r} has no valid key; use section.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def nest(key: list[str], value: Any) -> dict[str, Any]:
    """{"a": {"b": value}} for key ["a", "b"]."""
    out: dict[str, Any] = {key[-1]: value}
    for part in reversed(key[:-1]):
        out = {part: out}
    return out


def resolve(
    data: dict[str, Any] | None = None,
    overrides: list[str] | dict[str, Any] = (),  # type: ignore[assignment]
    base_dir: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Defaults ⊕ ``data`` ⊕ overrides, checked: unknown keys, wrong types and values outside their
    ranges (:mod:`ddrobot.ranges`) are InputErrors, raised before anything runs.

    ``overrides`` is a list of ``key=value`` strings or a mapping ``{"section.key": value}``.
    A relative ``robot.urdf`` from ``data`` (a scenario file's) is resolved against ``base_dir``;
    one given as an override (``--set``) against the working directory.
    """
    data = copy.deepcopy(data or {})
    items = overrides.items() if isinstance(overrides, dict) else (parse_override(o) for o in overrides)
    layers = [data] + [nest(k.split(".") if isinstance(k, str) else k, v) for k, v in items]
    kind = DEFAULTS["trajectory"]["kind"]
    for layer in layers:
        kind = (
            layer.get("trajectory", {}).get("kind", kind)
            if isinstance(layer.get("trajectory"), dict)
            else kind
        )
    scenario = copy.deepcopy(DEFAULTS)
    if kind == "radial":
        scenario["trajectory"].update(RADIAL_DEFAULTS)
    for layer in layers:
        _merge(scenario, layer, ())
    given = {key for layer in layers for key in _dotted(layer)}
    robot = scenario["robot"]
    urdf = robot["urdf"]
    robots = [layer.get("robot") for layer in layers[1:]]
    overridden = any(isinstance(r, dict) and "urdf" in r for r in robots)  # then relative to the cwd
    if robot["example"]:
        from ddrobot.examples import example

        path, entry = example(robot["example"])
        if urdf and Path(urdf).expanduser().resolve() != path.resolve():  # a resolved scenario has both
            raise InputError(
                f"robot.example: {robot['example']!r} is not allowed with robot.urdf = {urdf!r}; give one"
            )
        robot["urdf"] = str(path)
        robot["tool_frame"] = robot["tool_frame"] or entry.tool_frame
        if "robot.locked_joints" not in given:
            robot["locked_joints"] = list(entry.locked_joints)
    elif urdf:
        try:
            p = Path(urdf).expanduser()
            if not p.is_absolute() and base_dir is not None and not overridden:
                p = Path(base_dir) / p
            scenario["robot"]["urdf"] = str(p.resolve())
        except (OSError, RuntimeError, ValueError) as exc:  # a NUL byte, an unknown ~user, a loop
            raise InputError(f"robot.urdf: {urdf!r} is not allowed; not a usable path ({exc})") from None
    else:
        scenario["robot"]["urdf"] = str(BUNDLED_URDF)
    _controller_urdf(scenario, layers, base_dir)
    model = _size_per_motor(scenario, given)
    if not _kind_given(layers):
        _default_move(scenario, model)
    feedback = scenario["controller"]["feedback"]
    if feedback not in FEEDBACK_VARIANTS:
        raise InputError(
            f"controller.feedback: {feedback!r} is not allowed; use one of {', '.join(FEEDBACK_VARIANTS)}"
        )
    ranges.check(scenario)
    return scenario


def _controller_urdf(scenario: dict[str, Any], layers: list[dict[str, Any]], base_dir: Any) -> None:
    """controller.model.urdf made absolute: a scenario file's relative to the file, an override's
    relative to the working directory (as robot.urdf); a missing file is an InputError."""
    urdf = scenario["controller"]["model"]["urdf"]
    if not urdf:
        return
    overridden = any("urdf" in ((layer.get("controller") or {}).get("model") or {}) for layer in layers[1:])
    p = Path(urdf).expanduser()
    if not p.is_absolute() and base_dir is not None and not overridden:
        p = Path(base_dir) / p
    if not p.is_file():
        raise InputError(f"controller.model.urdf: file {urdf!r} does not exist")
    scenario["controller"]["model"]["urdf"] = str(p.resolve())


def _dotted(layer: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys a layer sets (its leaves; a list is a leaf)."""
    out = []
    for k, v in layer.items():
        key = f"{prefix}{k}"
        out.extend(_dotted(v, f"{key}.") if isinstance(v, dict) and key != "trajectory" else [key])
    return out


ROTOR_RATIO = 270.0  # link-side inertia over rotor inertia of the Table I arm's motor 1 (0.36 / 1.34e-3)


def robot_defaults(model: Any) -> dict[str, Any]:
    """Rigid defaults of a robot other than the bundled arm (ASSUMED, docs/model.md): each rotor
    (kg m², kg on a linear motor) 1/270 of its joint's link-side inertia at the neutral
    configuration, the Table I arm's ratio, so that every drive has the paper's motor-side
    picture; Table I's rotors on a radial arm's two motors; the URDF's effort limit as the torque
    limit (30 N m, 600 N where it gives none); the URDF's own tool link as the payload
    (:func:`ddrobot.defaults.robot_defaults`; the drive's and servo's: :func:`ddrobot.defaults.derive`)."""
    from ddrobot import defaults

    return defaults.robot_defaults(model)


def _kind_given(layers: list[dict[str, Any]]) -> bool:
    """Whether a layer names ``trajectory.kind`` (the paper's file does: ``ddrobot simulate``
    without a scenario runs the paper's radial move, which only the radial arm can)."""
    return any(isinstance(t := layer.get("trajectory"), dict) and "kind" in t for layer in layers)


def _default_move(scenario: dict[str, Any], model: Any) -> None:
    """A robot that is not the radial arm, in a scenario that names no ``trajectory.kind``: its
    default joint move (:func:`ddrobot.defaults.default_move`) over ``trajectory.duration_s``,
    with the scenario's ``settle_s`` and profile keys."""
    if model.is_radial_arm:
        return
    from ddrobot.defaults import default_move

    traj = scenario["trajectory"]
    move = default_move(model, float(traj.get("duration_s", DEFAULTS["trajectory"]["duration_s"])))
    for key in RADIAL_DEFAULTS:
        traj.pop(key, None)
    traj.update(move)


def _size_per_motor(scenario: dict[str, Any], given: set[str]) -> Any:
    """Every per-motor key sized to the robot's motor count (module docstring), and on a robot
    other than the bundled arm the defaults derived from it (:func:`ddrobot.defaults.derive`) for
    the keys not given. Returns the robot (:class:`ddrobot.model.RobotModel`)."""
    from ddrobot.model import RobotModel
    from ddrobot.robots import robot_model_args

    urdf = scenario["robot"]["urdf"]
    if Path(urdf).is_dir():
        raise InputError(f"robot.urdf: {urdf!r} is not allowed; it is not a file")
    if not Path(urdf).is_file():
        raise InputError(f"robot.urdf: file {urdf!r} does not exist")
    try:
        model = RobotModel.from_urdf(urdf, **robot_model_args(scenario))
    except InputError as exc:
        raise InputError(exc.args[0] if str(exc).startswith("robot.") else f"robot.urdf: {exc}") from None
    n = model.nq
    from ddrobot.defaults import is_bundled

    bundled = is_bundled(model)
    defaults = {} if bundled else robot_defaults(model)
    paper_value = scenario["plant"]["payload"]["use_urdf"] == DEFAULTS["plant"]["payload"]["use_urdf"]
    from ddrobot.defaults import DERIVED_KEYS

    unset = {key for key in DERIVED_KEYS if key not in given or get(scenario, key) == get(DEFAULTS, key)}
    notch = scenario["controller"]["notch"]
    paper_notch = DEFAULTS["controller"]["notch"]
    if notch["center_hz"] != paper_notch["center_hz"] and "controller.notch.center_hz" in given:
        unset -= {"controller.notch.centers_hz", "controller.notch.widths_hz"}  # the user's one notch
    if notch["width_hz"] != paper_notch["width_hz"] and "controller.notch.width_hz" in given:
        unset -= {"controller.notch.widths_hz"}
    if ("plant.payload.use_urdf" not in given or paper_value) and "plant.payload.use_urdf" in defaults:
        scenario["plant"]["payload"]["use_urdf"] = True
    for key in ranges.PER_MOTOR:
        section, *rest = key.split(".")
        node = scenario[section]
        for part in rest[:-1]:
            node = node[part]
        value = node[rest[-1]]
        if not value and key in ("plant.flex.stiffness", "controller.model.rotor_inertia",
                                 "controller.notch.centers_hz", "controller.notch.widths_hz"):
            continue  # [] = from frequency_hz; = robot.rotor_inertia; = center_hz, width_hz for all
        if value == get(DEFAULTS, key):  # the paper's value, given or not (the paper's file has it)
            given = given - {key}
        if key not in given and key in defaults:
            value = defaults[key]
        elif key not in given and len(set(value)) == 1:
            value = value[:1]
        if len(value) == 1:
            value = value * n
        if len(value) != n:
            raise InputError(
                f"{key}: {value!r} has {len(value)} values; the robot has {n} motors "
                f"({', '.join(model.motor_names)}): give {n} (one per motor) or one for all"
            )
        node[rest[-1]] = value
    if not bundled:
        from ddrobot.defaults import derive

        for d in derive(scenario, model):
            if d.key in unset:
                _set(scenario, d.key, d.value)
    return model


def _set(scenario: dict[str, Any], key: str, value: Any) -> None:
    node = scenario
    *path, last = key.split(".")
    for part in path:
        node = node[part]
    node[last] = value


def load(
    path: str | os.PathLike[str] | None = None,
    overrides: list[str] | dict[str, Any] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """Read a scenario TOML (default: the paper's experiment) and resolve it."""
    p = Path(path) if path is not None else PAPER_SCENARIO
    return resolve(read_toml(p, "scenario"), overrides, base_dir=p.parent)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's contents; a missing file or bad TOML is an InputError naming ``what``."""
    if not path.is_file():
        raise InputError(f"{what}: file {str(path)!r} does not exist")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{what} {str(path)!r}: not valid TOML ({exc})") from None


def get(scenario: dict[str, Any], key: str) -> Any:
    """The value at a dotted key, e.g. ``get(s, "plant.payload.mass")``."""
    node: Any = scenario
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise InputError(f"{key}: no such scenario key")
        node = node[part]
    return node


def to_toml(scenario: dict[str, Any]) -> str:
    """The resolved scenario as TOML text."""
    return tomli_w.dumps(scenario)


def scenario_hash(scenario: dict[str, Any]) -> str:
    """A short stable id of a resolved scenario (sweep case id)."""
    text = json.dumps(scenario, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
