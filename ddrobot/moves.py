"""Moves of any robot: the scenario's ``trajectory`` table → a motor-space :class:`Reference`.

Three families, one protocol (``kind``, ``duration`` in s, ``check(robot, t)``, ``sample(t, robot)``):

- the wafer arm's radial, rotational, step and sequence moves (:mod:`ddrobot.trajectory`), with the
  Z lift of a θ-R-Z handler ramped from ``z_start`` to ``z_end`` (m) over the move
  (:class:`RadialRobotMove`);
- ``kind = "joint"``: every motor from ``start`` to ``end`` along one profile, or a ``sequence`` of
  such steps (:class:`JointMove`);
- ``kind = "cartesian"``: the tool frame on a straight line, orientation held
  (:class:`ddrobot.cartesian.CartesianMove`).

Every reference carries the tool frame's position (forward kinematics of θr), and the checks of
:func:`check_limits` hold it to the URDF's position, velocity and effort limits before a run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from ddrobot.errors import InputError
from ddrobot.model import RobotModel
from ddrobot.profiles import PROFILES, MinimumJerk, Profile, _number
from ddrobot.references import JOINT_KEYS, LIFT_KEYS, check_limits, sample_times, tool_positions
from ddrobot.trajectory import DWELL_KEY, TRAJECTORY_KEYS, Move, Reference, _profile, _Table, build_move

__all__ = ["JOINT_KEYS", "JointMove", "RadialRobotMove", "RobotMove", "build_robot_move", "check_limits",
           "tool_positions"]  # fmt: skip

_JOINT_STEP_KEYS = ("end", "profile", "duration_s", "v_max", "a_max", "j_max")
RADIAL_KINDS = ("radial", "rotational", "step", "sequence")



class RobotMove(Protocol):
    """A move sampled into a motor-space reference of a given robot."""

    kind: str

    @property
    def duration(self) -> float:
        """s."""

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        """InputError unless the move can be sampled on ``robot`` at times ``t`` (s)."""

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        """The reference at times ``t`` (s), tool positions included."""








# ----------------------------------------------------------------------------- the wafer arm
@dataclass(frozen=True)
class RadialRobotMove:
    """A move of the radial arm (:mod:`ddrobot.trajectory`), the Z lift (if the robot has one)
    ramped from ``z_start`` to ``z_end`` (m; None = held at the robot's neutral height) by a
    minimum-jerk profile over the move's duration."""

    move: Move
    z_start: float | None = None
    z_end: float | None = None

    @property
    def kind(self) -> str:
        return self.move.kind

    @property
    def duration(self) -> float:
        return self.move.duration

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        self.check_robot(robot)
        self.move.check_workspace(robot.arm)

    def check_robot(self, robot: RobotModel) -> None:
        """InputError unless ``robot`` is a radial arm (with a lift if the move moves one)."""
        if not robot.is_radial_arm:
            raise InputError(
                f"trajectory.kind: {self.kind!r} is not allowed on this robot; radial moves need the "
                "belt-driven radial arm (two absolute revolute motors and a mimic wrist); give a 'joint' "
                "move (trajectory.start, .end) or a 'cartesian' one (experiments/ur5_joint_move.toml), or "
                "name no trajectory.kind in a scenario of the robot for its default move (ddrobot info)"
            )
        if robot.lift_motor is None and (self.z_start is not None or self.z_end is not None):
            raise InputError("trajectory.z_start: not allowed; the robot has no Z lift (a prismatic axis)")

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        t = sample_times(t)
        self.check(robot, t)
        arm = self.move.sample(t, robot.arm)
        n = robot.nq
        theta = np.tile(robot.neutral(), (len(t), 1))
        dtheta, ddtheta = np.zeros_like(theta), np.zeros_like(theta)
        motors = list(robot.arm_motors)
        theta[:, motors], dtheta[:, motors], ddtheta[:, motors] = arm.theta, arm.dtheta, arm.ddtheta
        if robot.lift_motor is not None:
            z0 = theta[0, robot.lift_motor] if self.z_start is None else self.z_start
            z1 = z0 if self.z_end is None else self.z_end
            s = MinimumJerk(self.duration).evaluate(t)
            i = robot.lift_motor
            theta[:, i], dtheta[:, i], ddtheta[:, i] = (
                z0 + (z1 - z0) * s.position,
                (z1 - z0) * s.velocity,
                (z1 - z0) * s.acceleration,
            )
        assert theta.shape[1] == n
        ref = replace(arm, theta=theta, dtheta=dtheta, ddtheta=ddtheta)
        return replace(ref, tool_position=tool_positions(robot, theta))


# ----------------------------------------------------------------------------- joint moves
@dataclass(frozen=True)
class JointMove:
    """Motor positions from ``start`` to each step's end in turn (rad, m on a prismatic axis), each
    step along its own profile (the step's largest motor excursion sets an s-curve's distance), or
    held for a dwell (``end`` None)."""

    start: np.ndarray
    steps: tuple[tuple[np.ndarray | None, Profile], ...]
    kind: str = "joint"

    @property
    def duration(self) -> float:
        return float(sum(p.duration for _, p in self.steps))

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        n = robot.nq
        for name, value in (("trajectory.start", self.start), *(
            (f"trajectory.end (step {i})", end) for i, (end, _) in enumerate(self.steps) if end is not None
        )):  # fmt: skip
            if len(value) != n:
                raise InputError(
                    f"{name}: {list(value)} has {len(value)} values; the robot has {n} motors "
                    f"({', '.join(robot.motor_names)})"
                )

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        t = sample_times(t)
        self.check(robot, t)
        n = len(self.start)
        theta = np.tile(np.asarray(self.start, dtype=float), (len(t), 1))
        dtheta, ddtheta = np.zeros_like(theta), np.zeros_like(theta)
        t0, here = 0.0, np.asarray(self.start, dtype=float)
        for end, profile in self.steps:
            target = here if end is None else np.asarray(end, dtype=float)
            after = t >= t0
            s = profile.evaluate(t[after] - t0)
            delta = target - here
            theta[after] = here + np.outer(s.position, delta)
            dtheta[after] = np.outer(s.velocity, delta)
            ddtheta[after] = np.outer(s.acceleration, delta)
            t0, here = t0 + profile.duration, target
        assert theta.shape[1] == n
        return Reference(t=t, theta=theta, dtheta=dtheta, ddtheta=ddtheta,
                         tool_position=tool_positions(robot, theta))  # fmt: skip


def _vector(name: str, value: Any, unit: str) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise InputError(f"{name}: {value!r} is not allowed; a list of numbers, one per motor ({unit})")
    return np.array([_number(f"{name}[{i}]", v, unit) for i, v in enumerate(value)])


def _joint_profile(table: _Table, delta: np.ndarray) -> Profile:
    return _profile(table, float(np.max(np.abs(delta))) if delta.size else 0.0, "rad (or m)")


def _joint(settings: Mapping[str, Any]) -> JointMove:
    for key in settings:
        if key not in JOINT_KEYS:
            raise InputError(
                f"trajectory.{key}: unknown key for a joint move; allowed: {', '.join(JOINT_KEYS)}"
            )
    defaults = {"profile": "minimum-jerk", "duration_s": 1.0, "shaper": "none"}  # joint moves are not shaped
    top = _Table(settings, "trajectory", defaults)
    top.choice("profile", PROFILES)
    start = _vector("trajectory.start", top.lookup("start")[1], "rad or m")
    if "sequence" not in settings:
        end = _vector("trajectory.end", top.lookup("end")[1], "rad or m")
        if len(end) != len(start):
            raise InputError(f"trajectory.end: {len(end)} values; trajectory.start has {len(start)}")
        return JointMove(start, ((end, _joint_profile(top, end - start)),))
    steps: list[tuple[np.ndarray | None, Profile]] = []
    here = start
    seq = settings["sequence"]
    if not isinstance(seq, list) or not seq:
        raise InputError(f"trajectory.sequence: {seq!r} is not allowed; a non-empty list of step tables")
    for i, values in enumerate(seq):
        name = f"trajectory.sequence[{i}]"
        if not isinstance(values, Mapping):
            raise InputError(f"{name}: {values!r} is not allowed; it must be a table")
        if DWELL_KEY in values:
            if len(values) > 1:
                raise InputError(
                    f"{name}: a dwell step has only the key {DWELL_KEY}; got {', '.join(values)}"
                )
            steps.append((None, MinimumJerk(_number(f"{name}.{DWELL_KEY}", values[DWELL_KEY], "s", True))))
            continue
        for key in values:
            if key not in _JOINT_STEP_KEYS:
                raise InputError(
                    f"{name}.{key}: unknown key; allowed: {', '.join(_JOINT_STEP_KEYS)}, {DWELL_KEY}"
                )
        step = _Table(values, name, defaults, parent=top)
        end = _vector(f"{name}.end", step.lookup("end")[1], "rad or m")
        if len(end) != len(start):
            raise InputError(f"{name}.end: {len(end)} values; trajectory.start has {len(start)}")
        steps.append((end, _joint_profile(step, end - here)))
        here = end
    return JointMove(start, tuple(steps))


# ----------------------------------------------------------------------------- factory
def build_robot_move(settings: Mapping[str, Any]) -> RobotMove:
    """The move of a scenario's ``trajectory`` table, for any robot (module docstring).

    Radial kinds take ``z_start``/``z_end`` (m) besides :func:`ddrobot.trajectory.build_move`'s keys.
    Keys of another kind are ignored (a scenario file's radial keys under ``--set
    trajectory.kind=joint``); a key no kind knows is an error.
    """
    kind = settings.get("kind", "radial")
    if kind == "fourier":  # the identification move of ddrobot excite
        from ddrobot.excitation import fourier_move

        return fourier_move(settings)
    if kind in ("joint", "cartesian"):
        from ddrobot.cartesian import CARTESIAN_KEYS, cartesian_move

        own = JOINT_KEYS if kind == "joint" else CARTESIAN_KEYS
        others = set(TRAJECTORY_KEYS) | set(LIFT_KEYS) | set(JOINT_KEYS) | set(CARTESIAN_KEYS)
        mine = {k: v for k, v in settings.items() if k in own or k not in others}  # others' keys: ignored
        return _joint(mine) if kind == "joint" else cartesian_move(mine)
    if kind not in RADIAL_KINDS:
        allowed = ", ".join((*RADIAL_KINDS, "joint", "cartesian"))
        raise InputError(f"trajectory.kind: {kind!r} is not allowed; use one of {allowed}")
    from ddrobot.cartesian import CARTESIAN_KEYS

    lift = {k: _number(f"trajectory.{k}", settings[k], "m") for k in LIFT_KEYS if k in settings}
    others = (set(JOINT_KEYS) | set(CARTESIAN_KEYS) | set(LIFT_KEYS)) - set(TRAJECTORY_KEYS)
    move = build_move({k: v for k, v in settings.items() if k not in others})
    return RadialRobotMove(move, lift.get("z_start"), lift.get("z_end", lift.get("z_start")))
