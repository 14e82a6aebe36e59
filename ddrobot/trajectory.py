"""Reference trajectories of the wafer and their motor-space references (docs/model.md,
docs/experiment.md, experiments/paper_radial_move.toml).

A move is a path of the wafer in the arm's radial coordinates — radial position r (m) along the
arm direction d = Tθ (rad) — timed by a normalized 1-D profile s(t) that rises from 0 to 1 and is
at rest at both ends. A radial move changes r at constant d (a straight line through the base
axis), a rotational move changes d at constant r, a dwell holds still and a sequence chains moves.

Sampling a move at times t gives a :class:`Reference`: the motor angles θr, θ̇r, θ̈r through the
inverse kinematics and its analytic chain rule (nothing is finite-differenced), and the wafer's
Cartesian position, velocity and acceleration, with e = (cos d, sin d) and e⊥ = (−sin d, cos d):

    p = r e,   ṗ = ṙ e + r ḋ e⊥,   p̈ = (r̈ − r ḋ²) e + (2 ṙ ḋ + r d̈) e⊥.

:func:`build_move` makes a move from a scenario's ``trajectory`` table.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from ddrobot.errors import InputError
from ddrobot.kinematics import RadialArm, polar_motion
from ddrobot.profiles import (
    PROFILES,
    MinimumJerk,
    Profile,
    ProfileSample,
    RuckigProfile,
    SCurve,
    Shaped,
    _number,
    _segment,
)

__all__ = [
    "DEFAULTS",
    "KINDS",
    "PROFILES",
    "Dwell",
    "MinimumJerk",
    "Move",
    "Pose",
    "Profile",
    "ProfileSample",
    "RadialMove",
    "RadialPath",
    "Reference",
    "RotationalMove",
    "SCurve",
    "StepMove",
    "MoveSequence",
    "build_move",
]

KINDS = ("radial", "rotational", "step", "sequence")
STEP_KEYS = (
    "kind", "profile", "r_start", "r_end", "direction", "radius", "direction_start", "direction_end",
    "duration_s", "v_max", "a_max", "j_max", "torque_limit", "shaper", "shaper_hz", "shaper_damping",
    "shaper_vibration",
)  # fmt: skip
DWELL_KEY = "dwell_s"
TRAJECTORY_KEYS = (*STEP_KEYS, "settle_s", "sequence")
DEFAULTS: dict[str, Any] = {
    "kind": "radial",
    "profile": "minimum-jerk",
    "r_start": 0.2,
    "r_end": 0.7,
    "direction": 0.0,
    "duration_s": 1.0,
    "torque_limit": 30.0,  # N m per motor: TOPP-RA's torque bound (the plant's default drive peak)
    "shaper": "none",
    "shaper_damping": 0.0,
    "shaper_vibration": 0.05,
}
SHAPING_KEYS = ("shaper", "shaper_hz", "shaper_damping", "shaper_vibration")
# sequence steps inherit these
_PROFILE_KEYS = ("profile", "duration_s", "v_max", "a_max", "j_max", "torque_limit", *SHAPING_KEYS)
_POSE_TOLERANCE = 1e-9  # m or rad: how far a move may start from where the previous one ended


# ------------------------------------------------------------------------------------ references
@dataclass(frozen=True)
class Pose:
    """Where the wafer is: radial position ``radius`` (m) along ``direction`` (rad)."""

    radius: float
    direction: float

    def matches(self, other: Pose) -> bool:
        """True if both coordinates agree within 1e-9 m / rad."""
        return math.isclose(self.radius, other.radius, rel_tol=0, abs_tol=_POSE_TOLERANCE) and math.isclose(
            self.direction, other.direction, rel_tol=0, abs_tol=_POSE_TOLERANCE
        )

    def __str__(self) -> str:
        return f"r = {self.radius:.6g} m, direction {self.direction:.6g} rad"


class RadialPath(NamedTuple):
    """A path in radial coordinates over time: r, ṙ, r̈ (m, m/s, m/s²) and d, ḋ, d̈ (rad, rad/s, rad/s²)."""

    radius: np.ndarray
    radial_velocity: np.ndarray
    radial_acceleration: np.ndarray
    direction: np.ndarray
    angular_velocity: np.ndarray
    angular_acceleration: np.ndarray


@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled reference: motor space (the controller's θr, θ̇r, θ̈r) and the tool's Cartesian path.

    Attributes
    ----------
    t : (N,) array
        Times, s.
    theta, dtheta, ddtheta : (N, n) arrays
        Motor positions, velocities and accelerations: rad, rad/s, rad/s² (m, m/s, m/s² on a
        prismatic axis).
    wafer_position, wafer_velocity, wafer_acceleration : (N, 2) arrays or None
        Wafer centre (x, y) in the base frame, m, m/s, m/s² (moves of the radial arm).
    radius, direction : (N,) arrays or None
        Radial position of the wafer, m, and arm direction, rad (unwrapped; the radial arm).
    tool_position : (N, 3) array or None
        The tool frame's origin in the base frame, m (filled in by
        :func:`ddrobot.moves.robot_reference` for every robot).
    """

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    wafer_position: np.ndarray | None = None
    wafer_velocity: np.ndarray | None = None
    wafer_acceleration: np.ndarray | None = None
    radius: np.ndarray | None = None
    direction: np.ndarray | None = None
    tool_position: np.ndarray | None = None


def _ramp(start: float, end: float, profile: Profile, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """A coordinate going from ``start`` to ``end`` along ``profile``: value and two time derivatives."""
    s = profile.evaluate(t)
    delta = end - start
    return start + delta * s.position, delta * s.velocity, delta * s.acceleration


def _hold(value: float, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """A coordinate held at ``value``: value and two (zero) time derivatives."""
    return np.full(t.shape, value), np.zeros(t.shape), np.zeros(t.shape)


def _given(kind: str, name: str, value: float | None) -> float:
    """``value``, or an InputError if a coordinate left to the previous move was never filled in."""
    if value is None:
        raise InputError(
            f"{kind} move: {name} is not set; give it, or put the move after another one in a sequence"
        )
    return value


def _optional(name: str, value: float | None, unit: str) -> float | None:
    """``value`` checked as a finite number (unit ``unit``), or None where it is left to a sequence."""
    return None if value is None else _number(name, value, unit)


def _check_distance(kind: str, profile: Profile, delta: float, unit: str) -> None:
    """The profile's own distance (an s-curve's) must be the move's, or its limits would not hold."""
    if profile.distance is not None and not math.isclose(profile.distance, abs(delta), rel_tol=1e-9):
        raise InputError(
            f"{kind} move: the profile is shaped for a distance of {profile.distance:.6g} {unit} but the "
            f"move spans {abs(delta):.6g} {unit}; build the profile for that distance"
        )


class Move(ABC):
    """A timed wafer move, sampled into a :class:`Reference` for a given arm.

    Every move starts and ends at rest. Subclasses give the path in radial coordinates; sampling
    (kinematics, wafer Cartesian quantities) is shared.
    """

    kind: str
    duration: float  # s

    @property
    @abstractmethod
    def start(self) -> Pose:
        """Pose at t ≤ 0."""

    @property
    @abstractmethod
    def end(self) -> Pose:
        """Pose at t ≥ duration."""

    @abstractmethod
    def path(self, t: np.ndarray) -> RadialPath:
        """The path in radial coordinates at times ``t`` (s, from the move's start)."""

    def following(self, previous: Pose) -> Move:
        """This move placed after one that ended at ``previous``: unset coordinates taken from it."""
        return self

    def check_workspace(self, arm: RadialArm) -> None:
        """Raise InputError unless the whole path is inside the arm's reach.

        r is monotonic along every elementary move, so its ends bound it.
        """
        lo, hi = arm.reach
        for where, pose in (("starts", self.start), ("ends", self.end)):
            if not lo < pose.radius < hi:
                raise InputError(
                    f"{self.kind} move {where} at r = {pose.radius:.6g} m, outside the workspace "
                    f"({lo:.4g}, {hi:.4g}) m of the arm"
                )

    def sample(self, t: np.ndarray, arm: RadialArm) -> Reference:
        """The reference at times ``t`` (s, 1-D, any order; before 0 and after the end at rest).

        Raises InputError if ``t`` is not a 1-D array of finite times or the path leaves the workspace.
        """
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise InputError(
                f"t: an array of shape {t.shape} is not allowed; give a 1-D array of finite times (s)"
            )
        self.check_workspace(arm)
        path = self.path(t)
        theta, dtheta, ddtheta = arm.inverse_derivatives(*path)
        position, velocity, acceleration = polar_motion(*path)
        return Reference(
            t=t,
            theta=theta,
            dtheta=dtheta,
            ddtheta=ddtheta,
            wafer_position=position,
            wafer_velocity=velocity,
            wafer_acceleration=acceleration,
            radius=path.radius,
            direction=path.direction,
        )


@dataclass(frozen=True)
class RadialMove(Move):
    """Straight-line move of the wafer from ``r_start`` to ``r_end`` (m) at a fixed ``direction`` (rad).

    ``direction=None`` takes the direction from the previous move in a :class:`MoveSequence`.
    """

    r_start: float
    r_end: float
    direction: float | None
    profile: Profile
    kind = "radial"

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_start", _number("radial move r_start", self.r_start, "m"))
        object.__setattr__(self, "r_end", _number("radial move r_end", self.r_end, "m"))
        object.__setattr__(self, "direction", _optional("radial move direction", self.direction, "rad"))
        _check_distance(self.kind, self.profile, self.r_end - self.r_start, "m")

    @property
    def duration(self) -> float:  # type: ignore[override]
        """s."""
        return self.profile.duration

    @property
    def start(self) -> Pose:
        return Pose(self.r_start, _given(self.kind, "direction", self.direction))

    @property
    def end(self) -> Pose:
        return Pose(self.r_end, _given(self.kind, "direction", self.direction))

    def following(self, previous: Pose) -> RadialMove:
        return self if self.direction is not None else replace(self, direction=previous.direction)

    def path(self, t: np.ndarray) -> RadialPath:
        return RadialPath(*_ramp(self.r_start, self.r_end, self.profile, t), *_hold(self.start.direction, t))


@dataclass(frozen=True)
class RotationalMove(Move):
    """Direction change from ``direction_start`` to ``direction_end`` (rad) at a fixed ``radius`` (m).

    ``radius=None`` takes the radius from the previous move in a :class:`MoveSequence`.
    """

    radius: float | None
    direction_start: float
    direction_end: float
    profile: Profile
    kind = "rotational"

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _optional("rotational move radius", self.radius, "m"))
        for name in ("direction_start", "direction_end"):
            object.__setattr__(self, name, _number(f"rotational move {name}", getattr(self, name), "rad"))
        _check_distance(self.kind, self.profile, self.direction_end - self.direction_start, "rad")

    @property
    def duration(self) -> float:  # type: ignore[override]
        """s."""
        return self.profile.duration

    @property
    def start(self) -> Pose:
        return Pose(_given(self.kind, "radius", self.radius), self.direction_start)

    @property
    def end(self) -> Pose:
        return Pose(_given(self.kind, "radius", self.radius), self.direction_end)

    def following(self, previous: Pose) -> RotationalMove:
        return self if self.radius is not None else replace(self, radius=previous.radius)

    def path(self, t: np.ndarray) -> RadialPath:
        return RadialPath(
            *_hold(self.start.radius, t), *_ramp(self.direction_start, self.direction_end, self.profile, t)
        )


@dataclass(frozen=True)
class Dwell(Move):
    """The wafer held still for ``duration`` (s) at ``radius`` (m), ``direction`` (rad).

    Left as None, radius and direction are where the previous move in a :class:`MoveSequence` ended.
    """

    duration: float
    radius: float | None = None
    direction: float | None = None
    kind = "dwell"

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration", _number("dwell duration", self.duration, "s", positive=True))
        object.__setattr__(self, "radius", _optional("dwell radius", self.radius, "m"))
        object.__setattr__(self, "direction", _optional("dwell direction", self.direction, "rad"))

    @property
    def start(self) -> Pose:
        return Pose(_given(self.kind, "radius", self.radius), _given(self.kind, "direction", self.direction))

    @property
    def end(self) -> Pose:
        return self.start

    def following(self, previous: Pose) -> Dwell:
        return replace(
            self,
            radius=previous.radius if self.radius is None else self.radius,
            direction=previous.direction if self.direction is None else self.direction,
        )

    def path(self, t: np.ndarray) -> RadialPath:
        pose = self.start
        return RadialPath(*_hold(pose.radius, t), *_hold(pose.direction, t))


@dataclass(frozen=True)
class StepMove(Move):
    """A reference step: the wafer's reference jumps from ``r_start`` to ``r_end`` (m) along
    ``direction`` (rad) just after t = 0, with zero reference velocity and acceleration (no
    feedforward). The step response of the loop, not a move a robot would be given; its duration is
    0 s, so the run is the settling time and the metrics count from the step.
    """

    r_start: float
    r_end: float
    direction: float
    kind = "step"
    duration = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_start", _number("step r_start", self.r_start, "m"))
        object.__setattr__(self, "r_end", _number("step r_end", self.r_end, "m"))
        object.__setattr__(self, "direction", _number("step direction", self.direction, "rad"))

    @property
    def start(self) -> Pose:
        return Pose(self.r_start, self.direction)

    @property
    def end(self) -> Pose:
        return Pose(self.r_end, self.direction)

    def path(self, t: np.ndarray) -> RadialPath:
        radius = np.where(t > 0, self.r_end, self.r_start)
        zero = np.zeros(t.shape)
        return RadialPath(radius, zero, zero, *_hold(self.direction, t))


class MoveSequence(Move):
    """Moves one after another; each starts where the previous one ended.

    Coordinates a move leaves as None (a radial move's direction, a rotational move's radius, a
    dwell's pose) are taken from the end of the previous move; the first move must give all of its
    own. Raises InputError for an empty sequence or a move that does not start where the previous
    one ended (within 1e-9 m / rad).

    Parameters
    ----------
    moves : iterable of Move
        The steps, in order.
    """

    kind = "sequence"

    def __init__(self, moves: Iterable[Move]) -> None:
        chained: list[Move] = []
        previous: Pose | None = None
        for i, move in enumerate(moves):
            if previous is not None:
                move = move.following(previous)
                if not move.start.matches(previous):
                    raise InputError(
                        f"sequence step {i} ({move.kind} move) starts at {move.start}, but step {i - 1} "
                        f"ends at {previous}: the path would jump"
                    )
            previous = move.end  # raises InputError if the first move leaves a coordinate unset
            chained.append(move)
        if not chained:
            raise InputError("sequence: no moves; give at least one")
        self.moves: tuple[Move, ...] = tuple(chained)
        self._knots = np.concatenate([[0.0], np.cumsum([m.duration for m in chained])])

    @property
    def duration(self) -> float:  # type: ignore[override]
        """Sum of the steps' durations, s."""
        return float(self._knots[-1])

    @property
    def start(self) -> Pose:
        return self.moves[0].start

    @property
    def end(self) -> Pose:
        return self.moves[-1].end

    def check_workspace(self, arm: RadialArm) -> None:
        for i, move in enumerate(self.moves):
            try:
                move.check_workspace(arm)
            except InputError as exc:
                raise InputError(f"sequence step {i}: {exc}") from None

    def path(self, t: np.ndarray) -> RadialPath:
        k = _segment(self._knots, t)
        out = np.empty((len(RadialPath._fields), t.size))
        for i, move in enumerate(self.moves):
            here = k == i
            if np.any(here):
                out[:, here] = move.path(t[here] - self._knots[i])
        return RadialPath(*out)


# ----------------------------------------------------------------------------- scenario factory
@dataclass(frozen=True)
class _Table:
    """A table of scenario keys, named for error messages, with defaults and (steps) a parent."""

    values: Mapping[str, Any]
    name: str
    defaults: Mapping[str, Any]
    parent: _Table | None = None

    def lookup(self, key: str) -> tuple[str, Any]:
        """(field name, value) of ``key``: own value, else the parent's profile keys, else the default."""
        if key in self.values:
            return f"{self.name}.{key}", self.values[key]
        if self.parent is not None and key in _PROFILE_KEYS:
            return self.parent.lookup(key)
        if key in self.defaults:
            return f"{self.name}.{key}", self.defaults[key]
        raise InputError(f"{self.name}.{key}: missing; this move needs it")

    def number(self, key: str, unit: str, positive: bool = False) -> float:
        return _number(*self.lookup(key), unit, positive)

    def choice(self, key: str, allowed: tuple[str, ...]) -> str:
        name, value = self.lookup(key)
        if value not in allowed:
            raise InputError(f"{name}: {value!r} is not allowed; use one of {', '.join(allowed)}")
        return value


def _table(values: Any, name: str, allowed: tuple[str, ...]) -> Mapping[str, Any]:
    """``values`` if it is a table with only ``allowed`` keys, else an InputError."""
    if not isinstance(values, Mapping):
        raise InputError(f"{name}: {values!r} is not allowed; it must be a table")
    for key in values:
        if key not in allowed:
            raise InputError(f"{name}.{key}: unknown key; allowed: {', '.join(allowed)}")
    return values


def _profile(
    table: _Table, distance: float, unit: str, line: tuple[float, float, float, float] | None = None
) -> Profile:
    """The profile the table describes, shaped if ``shaper`` is set. ``line`` = (r_start, r_end,
    direction_start, direction_end) (m, rad): the wafer's path, which TOPP-RA needs (radial and
    rotational moves only)."""
    kind = table.choice("profile", PROFILES)
    if kind == "minimum-jerk":
        base: Profile = MinimumJerk(table.number("duration_s", "s", positive=True))
    elif kind == "toppra":
        base = _toppra(table, line)
    else:
        limits = [
            table.number(k, f"{unit}/s{p}", positive=True)
            for k, p in (("v_max", ""), ("a_max", "²"), ("j_max", "³"))
        ]
        try:
            base = (SCurve if kind == "s-curve" else RuckigProfile)(distance, *limits)
        except InputError as exc:
            raise InputError(f"{table.name}: an {kind} needs a move of non-zero length ({exc})") from None
    return _shaped(table, base)


def _toppra(table: _Table, line: tuple[float, float, float, float] | None) -> Profile:
    from ddrobot.toppra_path import plan

    if line is None:
        raise InputError(
            f"{table.name}.profile: 'toppra' is not allowed for this move; radial and rotational moves only"
        )
    a_max = table.number("a_max", "m/s² (the wafer's acceleration)", positive=True)
    name, limit = table.lookup("torque_limit")
    limits = limit if isinstance(limit, list) else [limit] * 2
    if len(limits) == 1:
        limits = limits * 2
    for value in limits:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (math.isfinite(value) and value > 0)
        ):
            raise InputError(f"{name}: {limit!r} is not allowed; one number or two, each > 0 N m")
    if len(limits) != 2:
        raise InputError(f"{name}: {limit!r} is not allowed; one number or two (one per motor), each > 0 N m")
    return plan(*line, a_max, tuple(float(v) for v in limits))


def _shaped(table: _Table, base: Profile) -> Profile:
    """``base`` convolved with the table's input shaper (:mod:`ddrobot.shaping`), or as it is."""
    from ddrobot.shaping import SHAPERS, design

    kind = table.choice("shaper", SHAPERS)
    if kind == "none":
        return base
    frequency = table.number("shaper_hz", "Hz", positive=True)
    damping_name, damping = table.lookup("shaper_damping")
    damping = _number(damping_name, damping, "")
    if not 0 <= damping < 1:
        raise InputError(f"{damping_name}: {damping!r} is not allowed; ≥ 0 and < 1 (a damping ratio)")
    vibration_name, vibration = table.lookup("shaper_vibration")
    vibration = _number(vibration_name, vibration, "")
    if not 0 < vibration < 1:
        raise InputError(
            f"{vibration_name}: {vibration!r} is not allowed; > 0 and < 1 (EI's tolerated vibration ratio)"
        )
    shaper = design(kind, frequency, damping, vibration)
    return Shaped(base, shaper.amplitudes, shaper.times)


def _radial(table: _Table) -> RadialMove:
    r_start, r_end = table.number("r_start", "m"), table.number("r_end", "m")
    direction = table.number("direction", "rad")
    profile = _profile(table, abs(r_end - r_start), "m", (r_start, r_end, direction, direction))
    return RadialMove(r_start, r_end, direction, profile)


def _rotational(table: _Table) -> RotationalMove:
    d_start, d_end = table.number("direction_start", "rad"), table.number("direction_end", "rad")
    radius = table.number("radius", "m")
    profile = _profile(table, abs(d_end - d_start), "rad", (radius, radius, d_start, d_end))
    return RotationalMove(radius, d_start, d_end, profile)


def _step(table: _Table) -> StepMove:
    radii = table.number("r_start", "m"), table.number("r_end", "m")
    return StepMove(*radii, table.number("direction", "rad"))


_BUILDERS = {"radial": _radial, "rotational": _rotational}  # the kinds a sequence step may have


def _sequence(top: _Table) -> MoveSequence:
    name, steps = top.lookup("sequence")
    if not isinstance(steps, list) or not steps:
        raise InputError(f"{name}: {steps!r} is not allowed; give a non-empty list of step tables")
    previous = Pose(top.number("r_start", "m"), top.number("direction", "rad"))
    moves: list[Move] = []
    for i, values in enumerate(steps):
        step = f"{name}[{i}]"
        values = _table(values, step, (*STEP_KEYS, DWELL_KEY))
        if DWELL_KEY in values:
            if len(values) > 1:
                raise InputError(
                    f"{step}: a dwell step has only the key {DWELL_KEY}; got {', '.join(values)}"
                )
            duration = _number(f"{step}.{DWELL_KEY}", values[DWELL_KEY], "s", positive=True)
            move: Move = Dwell(duration, previous.radius, previous.direction)
        else:
            starts = {"r_start": previous.radius, "direction": previous.direction}
            starts |= {"radius": previous.radius, "direction_start": previous.direction}
            table = _Table(values, step, starts, parent=top)
            move = _BUILDERS[table.choice("kind", tuple(_BUILDERS))](table)
        moves.append(move)
        previous = move.end
    return MoveSequence(moves)


def build_move(settings: Mapping[str, Any]) -> Move:
    """The move a scenario's ``trajectory`` table describes (experiments/paper_radial_move.toml).

    Keys: ``kind`` (radial, rotational, step, sequence; default radial), ``profile`` (minimum-jerk,
    s-curve, ruckig, toppra; default minimum-jerk), ``duration_s`` (s, default 1.0; minimum-jerk),
    ``v_max``, ``a_max``, ``j_max`` (s-curve and ruckig: m/s, m/s², m/s³ for radial moves, rad/s,
    rad/s², rad/s³ for rotational ones; the duration follows from them; toppra: ``a_max`` is the
    bound on the wafer's acceleration, m/s², with ``torque_limit``, N m, one number or one per
    motor, default 30: :mod:`ddrobot.toppra_path`), ``shaper`` (none, zv, zvd, ei; default none)
    with ``shaper_hz`` (Hz, the mode), ``shaper_damping`` (its damping ratio, default 0) and
    ``shaper_vibration`` (EI's tolerated vibration, default 0.05): :mod:`ddrobot.shaping`,
    ``r_start``, ``r_end``, ``direction``
    (radial: m, m, rad; default 0.2, 0.7, 0), ``radius``, ``direction_start``, ``direction_end``
    (rotational: m, rad, rad; required; a step: :class:`StepMove`, r_start, r_end, direction),
    ``sequence`` (a list of step tables) and ``settle_s``
    (accepted and ignored: the simulation adds the settling time). Keys another kind does not use
    are ignored.

    A sequence starts at ``r_start`` along ``direction``. Each step is ``{dwell_s = x}`` or a table
    with ``kind`` (radial, rotational) and that kind's keys; it inherits ``profile``,
    ``duration_s``, the s-curve limits, ``torque_limit`` and the shaper keys from the trajectory
    table, and its start keys
    (``r_start``, ``direction``, ``radius``, ``direction_start``) default to where the previous
    step ended (given explicitly, they must match it). Its end key (``r_end``, ``direction_end``)
    is required.

    Raises InputError for unknown keys (naming the key and the allowed ones), a bad value (non-finite,
    a duration or limit ≤ 0, an unknown kind or profile) or a discontinuous sequence. Whether the
    path is inside the workspace is checked by :meth:`Move.sample`, which knows the arm.
    """
    top = _Table(_table(settings, "trajectory", TRAJECTORY_KEYS), "trajectory", DEFAULTS)
    kind = top.choice("kind", KINDS)
    if kind == "step":
        return _step(top)
    return _sequence(top) if kind == "sequence" else _BUILDERS[kind](top)
