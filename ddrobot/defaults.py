"""Every robot on its own defaults: the drive and servo values a scenario leaves unset, derived from
the robot (docs/model.md "Defaults of any robot").

The bundled Table I arm keeps the paper's values (experiments/paper_radial_move.toml). Any other
robot gets, for each key the user did not set (a value equal to the paper's counts as not set, as
the paper's file sets them all), a value from a stated rule. Each rule scales one of the paper's
figures to the robot, so every drive has the paper's picture (ASSUMED: the paper has one robot):

========================================  ========================================================
key                                       rule (source)
========================================  ========================================================
``robot.rotor_inertia``                   1/270 of the joint's link-side inertia at the neutral
                                          configuration (Table I: 0.36 kg m² on a 1.34e-3 rotor)
``plant.torque_limit``                    the URDF's effort limit (30 N m, 600 N where it has none)
``plant.flex`` springs                    K_i = κ M_link,ii, κ such that the lowest locked-rotor
                                          mode is ``plant.flex.frequency_hz`` (22 Hz, Table I)
``plant.friction.coulomb``                the rotor inertia × 224 rad/s² (0.3 N m on 1.34e-3 kg m²)
``plant.friction.viscous``                Coulomb × 1/6 s/rad (0.05 / 0.3)
``plant.ripple.amplitude``                Coulomb × 1/6 (0.05 / 0.3)
``controller.pd/dob/observer/filter``     the paper's 8, 5, 40, 20 Hz × f1 / 22 Hz, f1 the robot's
                                          lowest interfering mode; scaled down together so the
                                          observer stays below ``rate_hz / 20``
``controller.notch.centers_hz``           each motor's motor-side resonance (the free mode with the
                                          largest share of its rotor's kinetic energy)
``controller.notch.widths_hz``            centre × 150 / 330 (the paper's notch, Q = 2.2)
========================================  ========================================================

Friction scaled to the rotor keeps the tanh-smoothed Coulomb slope F_c / (ω_s J) at the paper's
4478 /s on every rotor (``plant.friction.smoothing`` stays the paper's 0.05 rad/s, one value per
robot), 1.1 to 1.5 times the fastest motor-side mode of the example robots: the RK4 substeps
(:mod:`ddrobot.engine.substeps`) stay at 3 to 4 on every robot, where the paper's 0.3 N m on a
wrist rotor 100 times lighter needs hundreds.

:func:`check_simulable` refuses a robot that cannot be simulated before the run, saying why: a
motor that moves no inertia (no rotor by the rule), a flexible mode at or above the Nyquist
frequency (its notch and its sampling; checked on robots on their own defaults, the bundled arm's
values being the paper's or the user's), a torque limit below the gravity load of the move.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ddrobot.errors import InputError
from ddrobot.flex import FlexibleDrive, locked_rotor_modes, sides
from ddrobot.model import TABLE_I_ROTOR_INERTIA, RobotModel

__all__ = [
    "DERIVED_KEYS",
    "FRICTION_PER_ROTOR_INERTIA",
    "GAIN_RATIOS",
    "NOTCH_WIDTH_RATIO",
    "OBSERVER_RATE_FRACTION",
    "PAPER_MODE_HZ",
    "RIPPLE_OVER_COULOMB",
    "ROTOR_RATIO",
    "VISCOUS_OVER_COULOMB",
    "Derived",
    "DriveModes",
    "check_simulable",
    "chosen",
    "default_move",
    "derive",
    "drive_modes",
    "format_chosen",
    "is_bundled",
    "motor_resonances",
    "robot_defaults",
]

ROTOR_RATIO = 270.0  # link-side inertia over rotor inertia of the Table I arm's motor 1 (0.36 / 1.34e-3)
PAPER_COULOMB, PAPER_VISCOUS, PAPER_RIPPLE = 0.3, 0.05, 0.05  # N m, N m s/rad, N m (docs/plant.md)
FRICTION_PER_ROTOR_INERTIA = PAPER_COULOMB / TABLE_I_ROTOR_INERTIA[0]  # rad/s² (N m per kg m²): 224
VISCOUS_OVER_COULOMB = PAPER_VISCOUS / PAPER_COULOMB  # s/rad (s/m)
RIPPLE_OVER_COULOMB = PAPER_RIPPLE / PAPER_COULOMB
PAPER_MODE_HZ = 22.0  # Table I's lowest interfering natural frequency
# the paper's bandwidths (Hz) at its 22 Hz mode: scaled with the robot's lowest mode
GAIN_RATIOS = {
    "controller.pd.bandwidth_hz": 8.0 / PAPER_MODE_HZ,
    "controller.dob.bandwidth_hz": 5.0 / PAPER_MODE_HZ,
    "controller.observer.bandwidth_hz": 40.0 / PAPER_MODE_HZ,
    "controller.filter.cutoff_hz": 20.0 / PAPER_MODE_HZ,
}
OBSERVER_RATE_FRACTION = 1.0 / 20.0  # the observer's bandwidth at most rate_hz / 20 (the paper's: / 50)
NOTCH_WIDTH_RATIO = 150.0 / 330.0  # the paper's notch: 150 Hz wide at 330 Hz
DEFAULT_MOVE_RAD, DEFAULT_MOVE_M = 0.15, 0.02  # the default joint move per motor (rad, m)
PRISMATIC_FALLBACK_N, REVOLUTE_FALLBACK_NM = 600.0, 30.0  # torque limits where the URDF gives none

# keys the rules set on a robot other than the bundled arm, where the user did not
DERIVED_KEYS = (
    "plant.friction.coulomb", "plant.friction.viscous", "plant.ripple.amplitude",
    *GAIN_RATIOS, "controller.notch.centers_hz", "controller.notch.widths_hz",
)  # fmt: skip


@dataclass(frozen=True)
class Derived:
    """One derived default: the scenario key, its value and the rule that gave it (with its source)."""

    key: str
    value: Any
    rule: str


def _sig(x: float, digits: int = 3) -> float:
    """``x`` rounded to ``digits`` significant figures (a value an engineer would write)."""
    return float(f"{x:.{digits}g}")


def is_bundled(model: RobotModel) -> bool:
    """The bundled Table I arm (or a payload variant of it): two absolute motors of a radial arm,
    which keeps the paper's values."""
    return model.is_radial_arm and model.nq == 2


def robot_defaults(model: RobotModel) -> dict[str, Any]:
    """The rigid defaults of a robot other than the bundled arm (module docstring): rotors 1/270 of
    each joint's link-side inertia at the neutral configuration (Table I's on a radial arm's two
    motors), the URDF's effort limits as the torque limits, the URDF's own tool link as the payload.

    InputError if a motor moves no inertia (its rule gives no rotor: the robot cannot be simulated).
    """
    effort = model.joint_limits()[3]
    prismatic = [kind == "prismatic" for kind in model.joint_kinds]
    link = np.diag(model.without_rotors().mass_matrix(model.neutral()))
    for i, m in enumerate(link):
        if not m > 1e-12 and i not in model.arm_motors:
            unit = "kg" if prismatic[i] else "kg m²"
            raise InputError(
                f"robot.rotor_inertia: motor {i + 1} ({model.motor_names[i]}) would get a zero rotor "
                "inertia; "
                f"its joint moves {m:.3g} {unit} at the neutral configuration, so the rule (1/270 of it) "
                "gives none and the motor has nothing to accelerate: give robot.rotor_inertia"
            )
    rotor = (link / ROTOR_RATIO).tolist()
    fallback = [PRISMATIC_FALLBACK_N if p else REVOLUTE_FALLBACK_NM for p in prismatic]
    limit = [float(e) if np.isfinite(e) else f for e, f in zip(effort, fallback, strict=True)]
    for i, j in zip(model.arm_motors, TABLE_I_ROTOR_INERTIA, strict=False):
        rotor[i], limit[i] = j, REVOLUTE_FALLBACK_NM
    return {"robot.rotor_inertia": rotor, "plant.torque_limit": limit, "plant.payload.use_urdf": True}


# ----------------------------------------------------------------------------- the drive's modes
@dataclass(frozen=True)
class DriveModes:
    """The flexible drive of a scenario on its robot as built, at the neutral configuration.

    ``interfering_hz``: the lowest interfering mode f1 (the lowest locked-rotor mode for the
    ``drive`` reading, the lowest free mode for ``distal``); ``free_hz``: the free modes
    (ascending); ``resonance_hz``: per motor, the free mode with the largest share of its encoder
    side's kinetic energy (what its encoder sees as its resonance). Hz.
    """

    interfering_hz: float
    free_hz: np.ndarray
    resonance_hz: np.ndarray


def motor_resonances(
    rotor_side: np.ndarray, link_mass: np.ndarray, stiffness: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Free modes (rad/s, ascending) of encoder side + springs + link side, and per motor the mode
    with the largest share of that motor's encoder-side kinetic energy (rad/s).

    ``rotor_side``: the rotor inertias (n,) or the encoder side's mass matrix (n, n), kg m²;
    ``link_mass`` (n, n), kg m²; ``stiffness`` (n,), N m/rad.
    """
    n = len(stiffness)
    rotor_side = np.asarray(rotor_side, dtype=float)
    rotor_mass = np.diag(rotor_side) if rotor_side.ndim == 1 else rotor_side
    mass = scipy.linalg.block_diag(rotor_mass, link_mass)
    k = np.diag(stiffness)
    eig, vec = scipy.linalg.eigh(np.block([[k, -k], [-k, k]]), mass)
    omega = np.sqrt(np.maximum(eig[n:], 0.0))  # the first n are the rigid motions
    shapes = vec[:, n:]
    share = shapes[:n] * (rotor_mass @ shapes[:n])  # motor i's encoder-side energy in each mode
    share /= np.einsum("ik,ij,jk->k", shapes, mass, shapes)[None, :]
    return omega, omega[np.argmax(share, axis=1)]


def _springs(scenario: dict[str, Any], as_built: RobotModel) -> FlexibleDrive:
    flex = scenario["plant"]["flex"]
    omega = 2 * np.pi * flex["frequency_hz"]
    if flex["stiffness"]:
        k = np.asarray(flex["stiffness"], dtype=float)
        return FlexibleDrive(k, (2 * flex["damping"] / omega) * k)
    distal = flex["distal_fraction"] if flex["reading"] == "distal" else None
    rotor_side, link = sides(as_built, distal)
    return FlexibleDrive.from_frequency(link, as_built.neutral(), omega, flex["damping"], rotor_side)


def drive_modes(scenario: dict[str, Any]) -> DriveModes | None:
    """The :class:`DriveModes` of a scenario whose per-motor keys are sized (None without
    ``plant.flex.enabled``), on the robot as built (where :func:`ddrobot.simulation.build_plant`
    sets the springs)."""
    from ddrobot.robots import build_robot

    flex = scenario["plant"]["flex"]
    if not flex["enabled"]:
        return None
    as_built = build_robot(scenario, controller=False, as_built=True)
    springs = _springs(scenario, as_built)
    distal = flex["distal_fraction"] if flex["reading"] == "distal" else None
    rotor_model, link = sides(as_built, distal)
    theta = as_built.neutral()
    link_mass = link.mass_matrix(theta)
    rotor = as_built.rotor_inertia if rotor_model is None else rotor_model.mass_matrix(theta)
    free, per_motor = motor_resonances(rotor, link_mass, springs.stiffness)
    if distal is None:
        lowest = float(locked_rotor_modes(link_mass, springs.stiffness)[0])
    else:
        lowest = float(free[0])
    hz = 1 / (2 * np.pi)
    return DriveModes(lowest * hz, free * hz, per_motor * hz)


# ----------------------------------------------------------------------------- the rules
def derive(scenario: dict[str, Any], model: RobotModel) -> list[Derived]:
    """The derived defaults (module docstring) of a scenario whose per-motor keys are sized, on
    ``model`` (the plant's robot; not the bundled arm), each with its rule. Motors of a radial
    arm keep the paper's friction and ripple (they are Table I's drives)."""
    n = model.nq
    rotor = np.asarray(scenario["robot"]["rotor_inertia"], dtype=float)
    prismatic = [kind == "prismatic" for kind in model.joint_kinds]
    coulomb = FRICTION_PER_ROTOR_INERTIA * rotor
    viscous, ripple = VISCOUS_OVER_COULOMB * coulomb, RIPPLE_OVER_COULOMB * coulomb
    for i in model.arm_motors:
        coulomb[i], viscous[i], ripple[i] = PAPER_COULOMB, PAPER_VISCOUS, PAPER_RIPPLE
    linear = " (N, N s/m on a prismatic axis)" if any(prismatic) else ""
    table = " (the paper's on the radial arm's motors)" if model.arm_motors else ""
    out = [
        Derived("plant.friction.coulomb", coulomb.tolist(),
                f"rotor inertia x {FRICTION_PER_ROTOR_INERTIA:.4g} rad/s², the paper's 0.3 N m on its "
                f"1.34e-3 kg m² rotor{linear}{table}: the Coulomb slope F_c/(ω_s J) is the paper's on "
                "every rotor"),
        Derived("plant.friction.viscous", viscous.tolist(), "Coulomb x 1/6 s/rad, the paper's 0.05 / 0.3"),
        Derived("plant.ripple.amplitude", ripple.tolist(), "Coulomb x 1/6, the paper's 0.05 / 0.3"),
    ]  # fmt: skip
    modes = drive_modes(scenario)
    rate = scenario["controller"]["rate_hz"]
    f1 = scenario["plant"]["flex"]["frequency_hz"] if modes is None else modes.interfering_hz
    scale = min(f1 / PAPER_MODE_HZ, OBSERVER_RATE_FRACTION * rate / 40.0)
    source = "plant.flex.frequency_hz (flex off)" if modes is None else (
        "its lowest locked-rotor mode" if scenario["plant"]["flex"]["reading"] == "drive"
        else "its lowest free mode (distal reading)")  # fmt: skip
    capped = scale < f1 / PAPER_MODE_HZ
    for key, ratio in GAIN_RATIOS.items():
        paper = ratio * PAPER_MODE_HZ
        why = (f"the paper's {paper:g} Hz x f1/22 Hz, f1 = {f1:.4g} Hz ({source})"
               + (f", scaled down with the others to keep the observer at rate_hz/20 = {rate / 20:g} Hz"
                  if capped else ""))  # fmt: skip
        out.append(Derived(key, _sig(paper * scale), why))
    if modes is not None:
        centres = [round(float(f), 1) for f in modes.resonance_hz]
        out.append(Derived("controller.notch.centers_hz", centres,
                           "each motor's motor-side resonance: the free mode with the largest share of its "
                           "rotor's kinetic energy, at the neutral configuration"))  # fmt: skip
        out.append(Derived("controller.notch.widths_hz", [round(NOTCH_WIDTH_RATIO * f, 1) for f in centres],
                           "centre x 150/330, the paper's notch (150 Hz wide at 330 Hz)"))  # fmt: skip
    assert all(len(d.value) == n for d in out if isinstance(d.value, list))
    return out


def default_move(model: RobotModel, duration_s: float = 1.0) -> dict[str, Any]:
    """The move a robot runs when its scenario gives none: every motor from the neutral
    configuration by 0.15 rad (0.02 m on a prismatic axis), towards the middle of its range, along
    a minimum-jerk profile of ``duration_s`` (s); a motor whose URDF velocity limit that speed
    (1.875 × step / duration at its peak) would exceed moves by the step that reaches half of its
    limit, and one with a range narrower than twice the step by a quarter of its range."""
    lower, upper, velocity, _ = model.joint_limits()
    if not np.array_equal(model.T, np.eye(model.nq)):  # absolute motors: the limits are the joints'
        lower, upper, velocity = (np.full(model.nq, np.inf) * s for s in (-1, 1, 1))
    start = model.neutral()
    step = np.where([k == "prismatic" for k in model.joint_kinds], DEFAULT_MOVE_M, DEFAULT_MOVE_RAD)
    step = np.minimum(step, 0.5 * velocity * duration_s / 1.875)
    span = upper - lower
    narrow = np.isfinite(span) & (span < 2 * step)
    step = np.where(narrow, 0.25 * span, step)
    sign = np.where(np.isfinite(upper) & (start + step > upper), -1.0, 1.0)
    end = start + sign * step
    return {"kind": "joint", "profile": "minimum-jerk", "start": [float(v) for v in start],
            "end": [float(v) for v in end], "duration_s": float(duration_s)}  # fmt: skip


# ----------------------------------------------------------------------------- refusals
def check_simulable(
    scenario: dict[str, Any], robot: RobotModel, reference: Any = None, *, modes: bool = True
) -> None:
    """InputError, naming the key and why, if the scenario's robot cannot be simulated: a flexible
    mode at or above the Nyquist frequency ``controller.rate_hz / 2`` (the servo cannot sample
    it), or (``reference``: the move's, sampled) a torque limit below the gravity load somewhere on
    the move (``modes`` False: only that). Zero rotor inertias are refused by the range checks and
    :func:`robot_defaults`."""
    rate = scenario["controller"]["rate_hz"]
    drive = drive_modes(scenario) if modes else None
    if drive is not None and len(drive.free_hz) and drive.free_hz[-1] >= 0.5 * rate:
        i = int(np.argmax(drive.resonance_hz))
        raise InputError(
            f"plant.flex: a flexible mode at {drive.free_hz[-1]:.4g} Hz (the motor-side resonance of motor "
            f"{i + 1}, {robot.motor_names[i]}) is not allowed; it is at or above the Nyquist frequency "
            f"{0.5 * rate:g} Hz of controller.rate_hz = {rate:g} Hz, which cannot sample it: raise rate_hz, "
            "lower plant.flex.frequency_hz or give heavier robot.rotor_inertia"
        )
    if reference is None:
        return
    limit = np.asarray(scenario["plant"]["torque_limit"], dtype=float)
    theta = np.asarray(reference.theta)
    every = max(1, len(theta) // 200)
    gravity = np.array([robot.gravity(th) for th in theta[::every]])
    worst = np.abs(gravity).max(axis=0)
    over = worst > limit
    if np.any(over):
        i = int(np.argmax(worst / limit))
        unit = "N" if robot.joint_kinds[i] == "prismatic" else "N m"
        raise InputError(
            f"plant.torque_limit: {scenario['plant']['torque_limit']!r} is not allowed; motor {i + 1} "
            f"({robot.motor_names[i]}) must hold a gravity load of {worst[i]:.4g} {unit} on this move, "
            f"above its limit of {limit[i]:.4g} {unit}: the robot cannot hold itself up"
        )


# ----------------------------------------------------------------------------- ddrobot info
def chosen(scenario: dict[str, Any]) -> list[dict[str, Any]]:
    """The defaults a resolved scenario of a robot alone (no keys but ``robot.urdf`` or
    ``robot.example``) chose, each as ``{"key", "value", "rule"}`` (``ddrobot info`` prints them):
    the rigid ones, the drive's springs and modes, friction and ripple, the servo's bandwidths and
    notch, and the default move. The bundled arm's are the paper's."""
    from ddrobot.robots import build_robot

    model = build_robot(scenario, controller=False)
    if is_bundled(model):
        rule = "the paper's values (experiments/paper_radial_move.toml documents them)"
        return [{"key": "*", "value": None, "rule": rule}]
    get = _getter(scenario)
    out = [
        {"key": "robot.rotor_inertia", "value": get("robot.rotor_inertia"),
         "rule": "1/270 of each joint's link-side inertia at the neutral configuration (Table I: 0.36 kg m² "
                 "on a 1.34e-3 kg m² rotor); Table I's on a radial arm's motors"},
        {"key": "plant.torque_limit", "value": get("plant.torque_limit"),
         "rule": "the URDF's effort limits (30 N m, 600 N where it gives none)"},
        {"key": "plant.payload.use_urdf", "value": get("plant.payload.use_urdf"),
         "rule": "the URDF's own tool link is the payload"},
    ]  # fmt: skip
    modes = drive_modes(scenario)
    if modes is not None:
        springs = _springs(scenario, build_robot(scenario, controller=False, as_built=True))
        out.append({"key": "plant.flex.stiffness", "value": springs.stiffness.tolist(),
                    "rule": f"[] in the scenario: K_i = κ M_link,ii with the lowest locked-rotor mode at "
                            f"plant.flex.frequency_hz = {get('plant.flex.frequency_hz'):g} Hz (Table I's "
                            "22 Hz) at the neutral configuration; free (motor-side) modes "
                            f"{', '.join(f'{f:.4g}' for f in modes.free_hz)} Hz"})  # fmt: skip
    for d in derive(scenario, model):
        out.append({"key": d.key, "value": get(d.key), "rule": d.rule})
    coulomb = np.asarray(get("plant.friction.coulomb"))
    rotor = np.asarray(get("robot.rotor_inertia"))
    smoothing = get("plant.friction.smoothing")
    slope = float(np.max(coulomb / (smoothing * rotor))) if np.all(rotor > 0) else float("inf")
    fastest = (
        "" if modes is None else f", {slope / (2 * np.pi * modes.free_hz[-1]):.2g} x the fastest free mode"
    )
    out.append({"key": "plant.friction.smoothing", "value": smoothing,
                "rule": "the paper's 0.05 rad/s (a regularization of the Coulomb step, one value per robot): "
                        f"slope F_c/(ω_s J) up to {slope:.4g} /s{fastest}"})  # fmt: skip
    out.append({"key": "trajectory", "value": dict(scenario["trajectory"]),
                "rule": "no move given: every motor 0.15 rad (0.02 m) from the neutral configuration towards "
                        "the middle of its range, minimum-jerk, slow enough for half the URDF's velocity "
                        "limits"})  # fmt: skip
    return out


def _getter(scenario: dict[str, Any]) -> Any:
    def get(key: str) -> Any:
        node: Any = scenario
        for part in key.split("."):
            node = node[part]
        return node

    return get


def format_chosen(rows: list[dict[str, Any]]) -> str:
    """The text of :func:`chosen` (``ddrobot info``)."""
    lines = ['defaults     (where a scenario sets none; docs/model.md "Defaults of any robot")']
    for row in rows:
        value = row["value"]
        if isinstance(value, list):
            text = "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
        elif isinstance(value, float):
            text = f"{value:.4g}"
        elif isinstance(value, dict):
            text = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                             for k, v in value.items()
                             if not isinstance(v, list))  # fmt: skip
            if "start" in value:
                start, end = ([round(v, 4) for v in value[k]] for k in ("start", "end"))
                text += f"; start {start}, end {end}"
        else:
            text = "" if value is None else str(value)
        lines.append(f"  {row['key']} = {text}" if text else f"  {row['key']}")
        lines.append(f"      {row['rule']}")
    return "\n".join(lines)
