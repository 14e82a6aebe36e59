"""Normalized motion profiles s(t): 0 before the start, 1 after the end, at rest at both ends.

A move scales a profile by its length (:mod:`ddrobot.trajectory` for the wafer arm's moves,
:mod:`ddrobot.moves` for joint moves, :mod:`ddrobot.cartesian` for straight lines of the tool).
Minimum jerk (a quintic of t/T), an s-curve of limited velocity, acceleration and jerk, Ruckig's
time-optimal jerk-limited profile, a piecewise-constant acceleration (the time-optimal path
parameterization of :mod:`ddrobot.toppra_path`), and any of them input-shaped
(:mod:`ddrobot.shaping`); all are evaluated exactly with their derivatives.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from ddrobot.errors import InputError

__all__ = [
    "PROFILES",
    "MinimumJerk",
    "PiecewiseAcceleration",
    "Profile",
    "ProfileSample",
    "RuckigProfile",
    "SCurve",
    "Shaped",
]

PROFILES = ("minimum-jerk", "s-curve", "ruckig", "toppra")


def _number(name: str, value: Any, unit: str, positive: bool = False) -> float:
    """``value`` as a float, or an InputError naming ``name`` if it is not a finite (positive) number."""
    bound = " > 0" if positive else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InputError(f"{name}: {value!r} is not allowed; it must be a finite number{bound} ({unit})")
    if positive and value <= 0:
        raise InputError(f"{name}: {value!r} {unit} is not allowed; it must be > 0")
    return float(value)


def _segment(knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the segment [knots[k], knots[k+1]) holding each time; times outside go to the end ones."""
    return np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)


# --------------------------------------------------------------------------------------- profiles
class ProfileSample(NamedTuple):
    """A normalized profile at some times: s (1), ṡ (1/s), s̈ (1/s²) and the jerk (1/s³)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


class Profile(Protocol):
    """A normalized 1-D motion profile: s = 0 at t ≤ 0, s = 1 at t ≥ ``duration``, at rest at both ends."""

    @property
    def duration(self) -> float:
        """Time from start to end, s."""
        ...

    @property
    def distance(self) -> float | None:
        """The move length the profile was shaped for (its limits are in those units); None if scale-free."""
        ...

    def evaluate(self, t: np.ndarray) -> ProfileSample:
        """s and its time derivatives at times ``t`` (s), exact."""
        ...


@dataclass(frozen=True)
class MinimumJerk:
    """Minimum-jerk profile s = 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T; peak s̈ = 10/√3 / T².

    Parameters
    ----------
    duration : float
        T, s (> 0).
    """

    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration", _number("duration", self.duration, "s", positive=True))

    @property
    def distance(self) -> None:
        """None: the profile is scale-free."""
        return None

    def evaluate(self, t: np.ndarray) -> ProfileSample:
        """s, ṡ, s̈ and jerk at times ``t`` (s); at rest before 0 and after T."""
        t = np.asarray(t, dtype=float)
        T = self.duration
        tau = np.clip(t / T, 0.0, 1.0)
        jerk = np.where((t >= 0) & (t <= T), 60.0 * (1 - 6 * tau + 6 * tau**2) / T**3, 0.0)
        return ProfileSample(
            position=tau**3 * (10 - 15 * tau + 6 * tau**2),
            velocity=30.0 * tau**2 * (1 - tau) ** 2 / T,
            acceleration=60.0 * tau * (1 - tau) * (1 - 2 * tau) / T**2,
            jerk=jerk,
        )


@dataclass(frozen=True)
class _JerkLimited:
    """A rest-to-rest move of constant-jerk segments over ``distance`` under v_max, a_max and
    j_max (> 0; m, m/s, m/s², m/s³ for a radial move, rad, rad/s, ... for a rotational one):
    the fields and the evaluation the jerk-limited profiles share."""

    distance: float
    v_max: float
    a_max: float
    j_max: float
    duration: float = field(init=False)
    _knots: np.ndarray = field(init=False, repr=False, compare=False)
    _jerks: np.ndarray = field(init=False, repr=False, compare=False)
    _states: np.ndarray = field(init=False, repr=False, compare=False)

    def _check_limits(self, label: str) -> None:
        """Each limit a finite number > 0, or an InputError naming ``label`` and the field."""
        units = {"distance": "m or rad", "v_max": "m/s or rad/s", "a_max": "m/s² or rad/s²",
                 "j_max": "m/s³ or rad/s³"}  # fmt: skip
        for name, unit in units.items():
            object.__setattr__(
                self, name, _number(f"{label} {name}", getattr(self, name), unit, positive=True)
            )

    def _set_segments(self, durations: np.ndarray, jerks: np.ndarray, states: np.ndarray) -> None:
        """Segment k lasts ``durations[k]`` (s) at jerk ``jerks[k]`` from ``states[k]`` = (x, v, a)."""
        knots = np.concatenate([[0.0], np.cumsum(durations)])
        object.__setattr__(self, "duration", float(knots[-1]))
        object.__setattr__(self, "_knots", knots)
        object.__setattr__(self, "_jerks", np.asarray(jerks, dtype=float))
        object.__setattr__(self, "_states", states)

    def evaluate(self, t: np.ndarray) -> ProfileSample:
        """s, ṡ, s̈ and jerk (normalized by ``distance``) at times ``t`` (s); at rest outside [0, T]."""
        return _piecewise_cubic(self._knots, self._jerks, self._states, self.distance, t)


@dataclass(frozen=True)
class SCurve(_JerkLimited):
    """The classic 7-segment jerk-limited profile over ``distance``, from rest to rest.

    Jerk +J, constant acceleration, jerk −J, cruise at v_max, then the mirror image. The
    constant-acceleration segments vanish when a_max is not reached and the cruise when v_max is
    not reached; the duration follows from the limits. The units are those of the move: m, m/s,
    m/s², m/s³ for a radial move, rad, rad/s, ... for a rotational one. :meth:`evaluate` gives the
    normalized s = x / distance.

    Parameters
    ----------
    distance : float
        Length of the move (> 0).
    v_max, a_max, j_max : float
        Peak velocity, acceleration and jerk (> 0).
    """

    def __post_init__(self) -> None:
        self._check_limits("s-curve")
        D, V, A, J = self.distance, self.v_max, self.a_max, self.j_max
        if V * J >= A * A:  # the acceleration limit is reached on the way to v_max
            tj, ta = A / J, V / A - A / J
        else:
            tj, ta = math.sqrt(V / J), 0.0
        tv = (D - V * (2 * tj + ta)) / V
        if tv < 0:  # v_max is not reached: the peak velocity v solves the distance instead
            tv = 0.0
            if D * J * J >= 2 * A**3:  # a_max still reached: v²/A + v A/J = D
                tj = A / J
                v = 0.5 * A * (-tj + math.sqrt(tj * tj + 4 * D / A))
                ta = v / A - tj
            else:  # a triangle in acceleration: D = 2 J tj³
                tj, ta = (D / (2 * J)) ** (1 / 3), 0.0
        durations = np.array([tj, ta, tj, tv, tj, ta, tj])
        jerks = np.array([J, 0.0, -J, 0.0, -J, 0.0, J])
        states = np.zeros((len(durations), 3))  # x, v, a at the start of each segment
        for k in range(1, len(durations)):
            x, v, a = states[k - 1]
            dt, j = durations[k - 1], jerks[k - 1]
            states[k] = (x + v * dt + a * dt**2 / 2 + j * dt**3 / 6, v + a * dt + j * dt**2 / 2, a + j * dt)
        self._set_segments(durations, jerks, states)


def _piecewise_cubic(
    knots: np.ndarray, jerks: np.ndarray, states: np.ndarray, distance: float, t: np.ndarray
) -> ProfileSample:
    """A rest-to-rest move of constant jerk ``jerks[k]`` on each [knots[k], knots[k+1]), starting each
    segment at ``states[k]`` = (x, v, a), normalized by ``distance``: 0 before, 1 after, exactly."""
    t = np.asarray(t, dtype=float)
    k = _segment(knots, t)
    dt = t - knots[k]
    x0, v0, a0 = states[k].T
    j = jerks[k]
    duration = knots[-1]
    moving = (t >= 0) & (t < duration)
    scale = np.where(moving, 1.0 / distance, 0.0)
    return ProfileSample(
        position=np.where(t < duration, scale * (x0 + v0 * dt + a0 * dt**2 / 2 + j * dt**3 / 6), 1.0),
        velocity=scale * (v0 + a0 * dt + j * dt**2 / 2),
        acceleration=scale * (a0 + j * dt),
        jerk=scale * j,
    )


@dataclass(frozen=True)
class RuckigProfile(_JerkLimited):
    """Ruckig's time-optimal jerk-limited rest-to-rest profile over ``distance`` (one degree of freedom).

    Ruckig (Berscheid and Kröger, 2021) gives the fastest move under the limits; from rest to rest
    it is the 7-segment profile of :class:`SCurve` (the test compares the two and the bang-bang
    bound), computed by the standard online trajectory generator. The segments Ruckig returns are
    evaluated exactly. Units as :class:`SCurve`.

    Parameters
    ----------
    distance : float
        Length of the move (> 0).
    v_max, a_max, j_max : float
        Peak velocity, acceleration and jerk (> 0).
    """

    def __post_init__(self) -> None:
        from ruckig import InputParameter, Result, Ruckig, Trajectory

        self._check_limits("ruckig")
        inp = InputParameter(1)
        inp.current_position, inp.target_position = [0.0], [self.distance]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [self.v_max], [self.a_max], [self.j_max]
        trajectory = Trajectory(1)
        result = Ruckig(1).calculate(inp, trajectory)
        if result != Result.Working:
            raise InputError(f"ruckig: no trajectory for these limits ({result})")
        phase = trajectory.profiles[0][0]
        durations = np.maximum(np.asarray(phase.t, dtype=float), 0.0)
        states = np.column_stack([phase.p[:7], phase.v[:7], phase.a[:7]])
        self._set_segments(durations, np.asarray(phase.j, dtype=float), states)


@dataclass(frozen=True)
class PiecewiseAcceleration:
    """A normalized profile of constant s̈ between ``knots`` (s), from rest at s = 0 to rest at s = 1.

    ``accelerations[k]`` (1/s²) holds on [knots[k], knots[k+1]); position and velocity follow by
    integration. The jerk is zero inside the segments (its impulses at the knots are not
    represented). The form of a time-optimal path parameterization (TOPP-RA: ṡ² linear in s on each
    grid interval). Scale-free (``distance`` None).
    """

    knots: tuple[float, ...]
    accelerations: tuple[float, ...]
    duration: float = field(init=False)
    _states: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        knots, acc = np.asarray(self.knots, dtype=float), np.asarray(self.accelerations, dtype=float)
        if knots.ndim != 1 or len(knots) != len(acc) + 1 or len(acc) < 1 or np.any(np.diff(knots) < 0):
            raise InputError("piecewise profile: knots must be increasing, one more than accelerations")
        dt = np.diff(knots)
        v = np.concatenate([[0.0], np.cumsum(acc * dt)])
        x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt + acc * dt**2 / 2)])
        object.__setattr__(self, "duration", float(knots[-1] - knots[0]))
        object.__setattr__(self, "_states", np.column_stack([x[:-1], v[:-1], acc]))
        object.__setattr__(self, "knots", tuple(float(k - knots[0]) for k in knots))

    @property
    def distance(self) -> None:
        """None: the profile is normalized."""
        return None

    @property
    def end_state(self) -> tuple[float, float]:
        """s and ṡ (1/s) the integration reaches at the end: (1, 0) up to the planner's tolerance."""
        x0, v0, a = self._states[-1]
        dt = self.knots[-1] - self.knots[-2]
        return float(x0 + v0 * dt + a * dt**2 / 2), float(v0 + a * dt)

    def evaluate(self, t: np.ndarray) -> ProfileSample:
        """s, ṡ, s̈ (and zero jerk) at times ``t`` (s); 0 before the start, 1 after the end."""
        t = np.asarray(t, dtype=float)
        knots = np.asarray(self.knots)
        out = _piecewise_cubic(knots, np.zeros(len(knots) - 1), self._states, 1.0, t)
        return out._replace(position=np.where(t < self.duration, out.position, 1.0))


@dataclass(frozen=True)
class Shaped:
    """``base`` convolved with an input shaper's impulses (:class:`ddrobot.shaping.Shaper`).

    s(t) = Σᵢ Aᵢ s_base(t − tᵢ): it lasts the base's duration plus the last impulse's time, keeps
    the base's distance (an s-curve's limits still hold: Σ Aᵢ = 1, Aᵢ ≥ 0) and is evaluated exactly.
    """

    base: Profile
    amplitudes: tuple[float, ...]
    times: tuple[float, ...]

    @property
    def duration(self) -> float:
        """s."""
        return float(self.base.duration + self.times[-1])

    @property
    def distance(self) -> float | None:
        """The base's distance."""
        return self.base.distance

    def evaluate(self, t: np.ndarray) -> ProfileSample:
        """s and its derivatives at times ``t`` (s): the weighted sum of the shifted base."""
        t = np.asarray(t, dtype=float)
        parts = [(a, self.base.evaluate(t - ti)) for a, ti in zip(self.amplitudes, self.times, strict=True)]
        return ProfileSample(*(sum(a * getattr(p, f) for a, p in parts) for f in ProfileSample._fields))
