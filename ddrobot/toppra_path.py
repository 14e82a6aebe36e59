"""Time-optimal path parameterization of the wafer arm's moves with TOPP-RA (docs/throughput.md).

The path is the move's straight line in the arm's radial coordinates, r = r₀ + Δr s and
d = d₀ + Δd s for s from 0 to 1, with the motor angles θ(s) from the exact inverse kinematics and
its path derivatives θ', θ''. TOPP-RA (Pham and Pham, 2018) finds the fastest s(t) from rest to rest
under second-order constraints along the path:

- the motor torques of the rigid arm, τ = M(θ) θ̈ + h(θ, θ̇) with θ̇ = θ' ṡ, θ̈ = θ' s̈ + θ'' ṡ²,
  |τᵢ| ≤ ``torque_limit``; the model is the bundled arm of Table I with its 58 g wafer and rotors
  (the profile is built from the trajectory table, which knows no other robot: the bound is the
  drive's, and the arm's torques at these accelerations are a few N m of the 30 N m);
- the wafer's acceleration, in the arm's frame (along e and e⊥)
  a_e = Δr s̈ − r Δd² ṡ²,  a_⊥ = 2 Δr Δd ṡ² + r Δd s̈,
  |a| ≤ ``a_max``: exactly |Δr s̈| ≤ a_max on a radial move; on a move that turns, the projections
  on 16 directions ≤ a_max cos(π/16), a polygon inside the circle.

TOPP-RA's answer is ṡ² piecewise linear in s on its grid, i.e. s̈ constant on each interval: a
:class:`ddrobot.profiles.PiecewiseAcceleration` (bang-bang on a radial move: the acceleration jumps,
so the move is usually shaped, :mod:`ddrobot.shaping`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ddrobot.errors import InputError
from ddrobot.profiles import PiecewiseAcceleration

__all__ = ["GRID", "plan"]

GRID = 400  # intervals of the TOPP-RA grid along s
DIRECTIONS = 16  # the wafer-acceleration polygon of a turning move


@functools.lru_cache(maxsize=1)
def _model():  # noqa: ANN202 - a RobotModel, imported late (Pinocchio)
    from ddrobot.model import RobotModel

    return RobotModel.from_urdf()


class _LinePath:
    """θ(s) (2 motors) along the radial-coordinate line, and s itself as a third coordinate, with
    their first and second derivatives in s (toppra's geometric-path interface)."""

    def __init__(self, r0: float, dr: float, d0: float, dd: float) -> None:
        self.r0, self.dr, self.d0, self.dd = r0, dr, d0, dd
        self.arm = _model().arm

    def __call__(self, ss: np.ndarray | float, order: int = 0) -> np.ndarray:
        s = np.atleast_1d(np.asarray(ss, dtype=float))
        r, d = self.r0 + self.dr * s, self.d0 + self.dd * s
        one, zero = np.ones_like(s), np.zeros_like(s)
        theta, first, second = self.arm.inverse_derivatives(r, self.dr * one, zero, d, self.dd * one, zero)
        own = (s, one, zero)[order]
        out = np.column_stack([(theta, first, second)[order], own])
        return out[0] if np.ndim(ss) == 0 else out

    eval = __call__

    def evald(self, ss: np.ndarray | float) -> np.ndarray:
        return self(ss, 1)

    def evaldd(self, ss: np.ndarray | float) -> np.ndarray:
        return self(ss, 2)

    @property
    def dof(self) -> int:
        return 3

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, 1.0])

    @property
    def waypoints(self) -> None:
        return None


@functools.lru_cache(maxsize=256)
def plan(
    r_start: float,
    r_end: float,
    direction_start: float,
    direction_end: float,
    a_max: float,
    torque_limit: tuple[float, ...] = (30.0, 30.0),
    grid: int = GRID,
) -> PiecewiseAcceleration:
    """The time-optimal normalized profile s(t) of the line from (r_start, direction_start) to
    (r_end, direction_end) (m, rad) under |a_wafer| ≤ ``a_max`` (m/s²) and |τᵢ| ≤ ``torque_limit``
    (N m per motor), from rest to rest (module docstring); ``grid`` intervals along s."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    toppra.setup_logging("WARNING")
    dr, dd = r_end - r_start, direction_end - direction_start
    if dr == 0 and dd == 0:
        raise InputError("trajectory.profile: 'toppra' needs a move of non-zero length")
    if len(torque_limit) != 2 or not all(math.isfinite(t) and t > 0 for t in torque_limit):
        raise InputError(
            f"trajectory.torque_limit: {list(torque_limit)!r} is not allowed; one number or two, each > 0 N m"
        )
    path = _LinePath(r_start, dr, direction_start, dd)
    model = _model()
    if dd == 0:
        units, bound = np.array([[1.0, 0.0], [-1.0, 0.0]]), a_max
    else:
        angles = 2 * np.pi * np.arange(DIRECTIONS) / DIRECTIONS
        units = np.column_stack([np.cos(angles), np.sin(angles)])
        bound = a_max * math.cos(math.pi / DIRECTIONS)

    def inv_dyn(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        theta, dtheta, ddtheta = q[:2], qd[:2], qdd[:2]
        tau = model.mass_matrix(theta) @ ddtheta + model.bias(theta, dtheta)
        s, sd, sdd = q[2], qd[2], qdd[2]
        r = r_start + dr * s
        along = dr * sdd - r * dd**2 * sd**2
        normal = 2 * dr * dd * sd**2 + r * dd * sdd
        return np.concatenate([tau, units @ np.array([along, normal])])

    n_w = 2 + len(units)
    f = np.zeros((4 + len(units), n_w))
    f[0:2, 0:2], f[2:4, 0:2] = np.eye(2), -np.eye(2)
    f[4:, 2:] = np.eye(len(units))
    g = np.concatenate([torque_limit, torque_limit, np.full(len(units), bound)])
    constraint = toppra.constraint.SecondOrderConstraint(
        inv_dyn, lambda q: f, lambda q: g, dof=3,
        discretization_scheme=toppra.constraint.DiscretizationType.Collocation,
    )  # fmt: skip
    gridpoints = np.linspace(0.0, 1.0, grid + 1)
    instance = toppra.algorithm.TOPPRA([constraint], path, gridpoints=gridpoints)
    sdd, sd, _ = instance.compute_parameterization(0.0, 0.0)
    if sd is None or not np.all(np.isfinite(sd)):
        raise InputError(
            f"trajectory.profile: TOPP-RA found no parameterization under a_max = {a_max:g} m/s² and "
            f"torque_limit = {list(torque_limit)} N m"
        )
    sd = np.maximum(np.asarray(sd, dtype=float), 0.0)
    ds = np.diff(gridpoints)
    dt = 2 * ds / (sd[:-1] + sd[1:])
    acc = (sd[1:] ** 2 - sd[:-1] ** 2) / (2 * ds)
    knots = np.concatenate([[0.0], np.cumsum(dt)])
    return PiecewiseAcceleration(tuple(knots.tolist()), tuple(acc.tolist()))
