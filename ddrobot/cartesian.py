"""Cartesian moves of any robot (``trajectory.kind = "cartesian"``): the tool frame's origin on a
straight line in the base frame, its orientation held.

The path is p(s) = p0 + s Δ with R(s) = R0, (p0, R0) the tool pose at ``start`` and s(t) ∈ [0, 1] a
normalized profile (:mod:`ddrobot.trajectory`). The joint reference follows the path by
continuation in s: every point is predicted from the previous one by a Runge–Kutta step of the
minimum-norm rate equation dθ/ds = J⁺ x' (x' = [Δ; 0], J the task Jacobian in motor
coordinates) and then corrected by damped-least-squares (DLS) Newton iterations on the pose error
to :data:`IK_TOLERANCE`. The time derivatives are analytic (nothing is finite-differenced):

    θ̇ = θ' ṡ,   θ̈ = θ'' ṡ² + θ' s̈,   θ' = J⁺ x',   θ'' = (dJ⁺/ds) x',

with dJ⁺/ds from dJ/ds = J̇(q, T θ') (Pinocchio's Jacobian time variation). For a square J this is
θ̈ = J⁺(ẍ − J̇ θ̇); for a redundant robot (Panda: 7 motors, a 6-D task) the term
(I − J⁺J) J̇ᵀ (J Jᵀ)⁻¹ ẋ is added, without which the minimum-norm θ̈ would not be the derivative of
the minimum-norm θ̇. Because the predictor integrates that same rate equation, θ̇ is the derivative
of θ and θ̈ that of θ̇ (the reference does not depend on the sampling grid beyond ~1e-12).

Task: a robot with 6 or more motors holds position and orientation (6-D task, rows of the
LOCAL_WORLD_ALIGNED frame Jacobian: linear velocity of the tool origin, m/s, and angular
velocity, rad/s, both in base axes). A robot with fewer than 6 motors (a planar 2-link arm, a
SCARA, the wafer handler) follows the position only (3-D task, orientation free); the line must
then lie where the tool can go (the plane of a planar arm), or it is unreachable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv, dposv

from ddrobot.errors import InputError
from ddrobot.model import RobotModel
from ddrobot.references import sample_times
from ddrobot.trajectory import PROFILES, Profile, Reference, _check_distance, _number, _profile, _Table

__all__ = [
    "CARTESIAN_KEYS",
    "IK_TOLERANCE",
    "LIMIT_MARGIN",
    "PATH_STEP",
    "SINGULAR_THRESHOLD",
    "CartesianMove",
    "cartesian_move",
]

CARTESIAN_KEYS = ("kind", "start", "displacement", "profile", "duration_s", "v_max", "a_max", "j_max",
                  "settle_s")  # fmt: skip
IK_TOLERANCE = 1e-10  # m and rad: the largest position error |p − p*| and orientation error |log(R* Rᵀ)|
SINGULAR_THRESHOLD = 1e-3  # the smallest singular value of the task Jacobian allowed (m/rad, rad/rad)
PATH_STEP = 0.5e-3  # m: the path is solved and checked at least this finely, besides at every sample
LIMIT_MARGIN = 1e-9  # rad or m: a joint this close to a limit is on it, not past it
DAMPING = 1e-6  # DLS damping λ of the corrector: Δθ = Jᵀ (J Jᵀ + λ² I)⁻¹ e (m, rad)
MAX_ITERATIONS = 30  # DLS corrector iterations per path point
JOINT_STEP = 0.01  # rad or m: the largest motor change of one predictor sub-step
MAX_CORRECTION = 1e-3  # rad or m: a corrector moving a joint further has left the followed branch
_DEFAULTS = {"kind": "cartesian", "profile": "minimum-jerk", "duration_s": 1.0, "shaper": "none"}


@dataclass(frozen=True)
class _Path:
    """The solved path at its distinct points s (sorted, index k)."""

    s: np.ndarray  # (K,)
    theta: np.ndarray  # (K, n) motor positions, rad or m
    dtheta_ds: np.ndarray  # (K, n) θ' = dθ/ds
    ddtheta_ds: np.ndarray  # (K, n) θ'' = d²θ/ds²
    tool: np.ndarray  # (K, 3) tool origin, m (forward kinematics of θ)


@dataclass(frozen=True, eq=False)
class CartesianMove:
    """Straight line of the tool frame's origin by ``displacement`` (m, base frame) from its pose at
    ``start``, orientation held (position only on a robot with fewer than 6 motors).

    Parameters
    ----------
    start : (n,) array or None
        Motor coordinates of the start (rad; m on a prismatic axis); None = ``robot.neutral()``.
    displacement : (3,) array
        Δ, m, in the base frame: the tool origin goes from p0 to p0 + Δ.
    profile : Profile
        The normalized timing s(t) (an s-curve's limits are along the path: m/s, m/s², m/s³).

    Notes
    -----
    :meth:`check` (which :meth:`sample` runs too) raises a one-line InputError if the path leaves
    the reachable workspace, crosses a joint limit (``joint_limits()``; a joint whose URDF limits
    are equal, lower = upper, as some exporters write for "none", counts as unlimited) or passes
    within :data:`SINGULAR_THRESHOLD` of a singularity. The path is solved at every sample time and
    at least every :data:`PATH_STEP` of path length, so the checks do not depend on the sampling.
    """

    start: np.ndarray | None
    displacement: np.ndarray
    profile: Profile
    kind = "cartesian"
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        delta = np.array(self.displacement, dtype=float)
        if delta.shape != (3,) or not np.all(np.isfinite(delta)):
            raise InputError(
                f"trajectory.displacement: {self.displacement!r} is not allowed; 3 finite numbers (m)"
            )
        delta.setflags(write=False)
        object.__setattr__(self, "displacement", delta)
        if self.start is not None:
            start = np.array(self.start, dtype=float)
            if start.ndim != 1 or not np.all(np.isfinite(start)):
                raise InputError(
                    f"trajectory.start: {self.start!r} is not allowed; a list of finite numbers, "
                    "one per motor (rad or m)"
                )
            start.setflags(write=False)
            object.__setattr__(self, "start", start)
        _check_distance(self.kind, self.profile, float(np.linalg.norm(delta)), "m")

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the cached solution (it holds the robot)."""
        return {**self.__dict__, "_cache": {}}

    @property
    def duration(self) -> float:
        """The move's duration, s (the profile's)."""
        return float(self.profile.duration)

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        """Raise InputError unless ``robot`` can follow the path, sampled at times ``t`` (s).

        Parameters
        ----------
        robot : RobotModel
            The robot; its tool frame follows the line.
        t : (N,) array
            Sample times, s (any order; before 0 and after :attr:`duration` the move is at rest).

        Raises
        ------
        InputError
            A wrong-length start; a path point the inverse kinematics does not reach to
            :data:`IK_TOLERANCE` (m, rad); a joint outside its limits; a task Jacobian whose
            smallest singular value is below :data:`SINGULAR_THRESHOLD`. One line, naming the
            time, s and the tool position.
        """
        self._solved(robot, sample_times(t))

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        """The reference at times ``t`` (s): θ (rad, m), θ̇ (rad/s, m/s), θ̈ (rad/s², m/s²) and the
        tool origin (m, forward kinematics of θ). Runs :meth:`check` first (one solve for both)."""
        t = sample_times(t)
        path, index = self._solved(robot, t)
        s = self.profile.evaluate(t)
        d1, d2 = path.dtheta_ds[index], path.ddtheta_ds[index]
        return Reference(
            t=t,
            theta=path.theta[index],
            dtheta=d1 * s.velocity[:, None],
            ddtheta=d2 * (s.velocity**2)[:, None] + d1 * s.acceleration[:, None],
            tool_position=path.tool[index],
        )

    # ------------------------------------------------------------------------- solving
    def _solved(self, robot: RobotModel, t: np.ndarray) -> tuple[_Path, np.ndarray]:
        """The path solved at the samples ``t`` (and the fine grid) and each sample's point index."""
        cached = self._cache.get("last")
        if cached is not None and cached[0] is robot and np.array_equal(cached[1], t):
            if isinstance(cached[2], InputError):  # the same verdict as the check just made
                raise InputError(str(cached[2])) from None
            return cached[2], cached[3]
        try:
            path, index = self._solve(robot, t)
        except InputError as exc:
            self._cache["last"] = (robot, t.copy(), exc, None)
            raise
        self._cache["last"] = (robot, t.copy(), path, index)
        return path, index

    def _solve(self, robot: RobotModel, t: np.ndarray) -> tuple[_Path, np.ndarray]:
        """Solve at the distinct s of the samples and of a time grid fine enough for PATH_STEP."""
        start = robot.neutral() if self.start is None else self.start
        if len(start) != robot.nq:
            raise InputError(
                f"trajectory.start: {[float(x) for x in start]} has {len(start)} values; the robot has "
                f"{robot.nq} motors ({', '.join(robot.motor_names)})"
            )
        T = self.duration
        length = float(np.linalg.norm(self.displacement))
        grid = np.linspace(0.0, T, max(201, 2 * math.ceil(length / PATH_STEP) + 1))
        times = np.concatenate([np.clip(t, 0.0, T), grid])
        s_all = np.clip(self.profile.evaluate(times).position, 0.0, 1.0)
        s_points, first, inverse = np.unique(s_all, return_index=True, return_inverse=True)
        path = _Solver(robot, np.asarray(start, dtype=float), self.displacement).solve(s_points, times[first])
        return path, inverse.ravel()[: len(t)]





def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.6g}" for x in p) + ") m"


class _Solver:
    """Predictor–corrector continuation of the inverse kinematics along p0 + s Δ, R0."""

    def __init__(self, robot: RobotModel, start: np.ndarray, delta: np.ndarray) -> None:
        self.robot = robot
        self.model = robot.pin_model
        self.data = self.model.createData()
        name = robot.spec.tool_frame  # a link's (BODY) frame first: a joint may share its name
        body = self.model.existFrame(name, pin.FrameType.BODY)
        self.frame = self.model.getFrameId(name, pin.FrameType.BODY) if body else self.model.getFrameId(name)
        self.T = robot.T
        self.rows = slice(0, 6) if robot.nq >= 6 else slice(0, 3)
        self.m = 6 if robot.nq >= 6 else 3
        self.delta = delta
        self.x1 = np.concatenate([delta, np.zeros(3)])[self.rows]  # x' = dx/ds
        self.start = start
        self.speed = float(np.linalg.norm(self.x1))  # |x'|, m
        self.ds_max = min(0.01, PATH_STEP / max(self.speed, 1e-300))  # the longest RK4 sub-step in s
        pose = self._pose(start)
        self.p0, self.R0 = pose.translation.copy(), pose.rotation.copy()

    # --------------------------------------------------------------- kinematics
    def _pose(self, theta: np.ndarray) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, self.T @ theta)
        return pin.updateFramePlacement(self.model, self.data, self.frame)

    def _jacobian(self, theta: np.ndarray) -> np.ndarray:
        q = self.T @ theta
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame, pin.LOCAL_WORLD_ALIGNED)[
            self.rows
        ] @ self.T

    def _rate(self, jac: np.ndarray) -> np.ndarray:
        """θ' = J⁺ x' (exact if square, minimum norm if wide, least squares if tall); LinAlgError if
        J is singular. LAPACK directly: numpy's solve costs more in overhead than in arithmetic."""
        m, n = jac.shape
        if m == n:
            _, _, x, info = dgesv(jac, self.x1)
        elif m < n:
            _, w, info = dposv(jac @ jac.T, self.x1)
            x = jac.T @ w
        else:
            _, x, info = dposv(jac.T @ jac, jac.T @ self.x1)
        if info != 0:
            raise np.linalg.LinAlgError("singular task Jacobian")
        return x

    def _error(self, theta: np.ndarray, s: float) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Task error e (target − actual), |position error| (m), |orientation error| (rad), tool."""
        pose = self._pose(theta)
        tool = pose.translation.copy()
        e_p = self.p0 + s * self.delta - tool
        err_p = math.sqrt(e_p @ e_p)
        if self.m == 3:
            return e_p, err_p, 0.0, tool
        e_r = pin.log3(self.R0 @ pose.rotation.T)
        return np.concatenate([e_p, e_r]), err_p, math.sqrt(e_r @ e_r), tool

    def _correct(self, theta: np.ndarray, s: float) -> tuple[np.ndarray | None, np.ndarray, str]:
        """DLS Newton iterations to the pose at s: (θ or None, tool position, why it failed)."""
        lam2 = DAMPING**2
        for _ in range(MAX_ITERATIONS):
            if not np.all(np.isfinite(theta)):
                break
            e, err_p, err_r, tool = self._error(theta, s)
            if err_p <= IK_TOLERANCE and err_r <= IK_TOLERANCE:
                return theta, tool, ""
            jac = self._jacobian(theta)
            if self.m <= jac.shape[1]:
                step = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(self.m), e)
            else:
                step = np.linalg.solve(jac.T @ jac + lam2 * np.eye(jac.shape[1]), jac.T @ e)
            theta = theta + step
        if not np.all(np.isfinite(theta)):
            return None, self.p0 + s * self.delta, "diverges"
        _, err_p, err_r, _ = self._error(theta, s)
        what = f"{err_p:.2g} m" + ("" if self.m == 3 else f", {err_r:.2g} rad")
        return None, self.p0 + s * self.delta, f"stops {what} short after {MAX_ITERATIONS} iterations"

    # --------------------------------------------------------------- the path
    def solve(self, s: np.ndarray, times: np.ndarray) -> _Path:
        """θ, θ', θ'' and the tool at the sorted distinct points ``s`` (times ``times``, s), or InputError."""
        n, K = self.robot.nq, len(s)
        theta = np.empty((K, n))
        rate = np.empty((K, n))
        jac = np.empty((K, self.m, n))
        djac = np.empty((K, self.m, n))
        tool = np.empty((K, 3))
        here, s_here = self.start.copy(), 0.0  # s[0] = 0: the grid holds t = 0
        failure: tuple[int, str] | None = None
        done = 0
        theta[0], jac[0], tool[0] = here, self._jacobian(here), self.p0
        try:
            rate_here = self._rate(jac[0])
        except np.linalg.LinAlgError:
            rate_here, failure, done = None, (0, "singular"), 1
        for k in range(K if rate_here is not None else 0):
            guess = self._predict(here, s_here, float(s[k]), rate_here)
            solved, tool[k], why = self._correct(guess, float(s[k]))
            if solved is not None and np.max(np.abs(solved - guess)) > MAX_CORRECTION:
                why = f"jumps by {np.max(np.abs(solved - guess)):.3g} rad (or m) off the branch followed"
                solved = None
            if solved is None:
                failure = (k, why)
                break
            theta[k] = solved
            jac[k] = self._jacobian(solved)
            done = k + 1
            try:
                rate[k] = self._rate(jac[k])
            except np.linalg.LinAlgError:
                failure = (k, "singular")
                break
            if np.linalg.norm(rate[k]) * SINGULAR_THRESHOLD > self.speed:  # |θ'| ≤ |x'| / σ_min: σ_min is
                failure = (k, "singular")  # below the threshold; stop before the rates blow up
                break
            pin.computeJointJacobiansTimeVariation(self.model, self.data, self.T @ solved, self.T @ rate[k])
            djac[k] = pin.getFrameJacobianTimeVariation(
                self.model, self.data, self.frame, pin.LOCAL_WORLD_ALIGNED
            )[self.rows] @ self.T
            here, s_here, rate_here = solved, float(s[k]), rate[k]
        u, sigma, vt = np.linalg.svd(jac[:done], full_matrices=False)
        self._check(theta[:done], sigma[:, -1], tool, s, times, failure)
        pinv = np.swapaxes(vt, 1, 2) / sigma[:, None, :] @ np.swapaxes(u, 1, 2)  # J⁺ = V Σ⁻¹ Uᵀ
        return _Path(s, theta, rate, _second(jac, djac, pinv, rate, self.x1), tool)

    def _predict(self, theta: np.ndarray, s0: float, s1: float, rate0: np.ndarray) -> np.ndarray:
        """θ at s1 by classic RK4 sub-steps of dθ/ds = J⁺(θ) x' from θ at s0 (rate0 = its θ')."""
        span = s1 - s0
        if span <= 0:
            return theta.copy()
        moves = float(np.max(np.abs(rate0))) * span  # the joints' largest excursion, rad or m
        steps = min(max(1, math.ceil(span / self.ds_max), math.ceil(moves / JOINT_STEP)), 100_000)
        h = span / steps
        k1 = rate0
        try:
            for i in range(steps):
                if i:
                    k1 = self._rate(self._jacobian(theta))
                k2 = self._rate(self._jacobian(theta + 0.5 * h * k1))
                k3 = self._rate(self._jacobian(theta + 0.5 * h * k2))
                k4 = self._rate(self._jacobian(theta + h * k3))
                theta = theta + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        except np.linalg.LinAlgError:
            return np.full_like(theta, np.nan)
        return theta

    # --------------------------------------------------------------- checks
    def _check(self, theta: np.ndarray, sigma: np.ndarray, tool: np.ndarray, s: np.ndarray, times: np.ndarray,
               failure: tuple[int, str] | None) -> None:  # fmt: skip
        """The earliest problem along the path, as one InputError (none: return): θ and the task
        Jacobian's smallest singular value ``sigma`` at the points solved, ``failure`` the point
        (index, reason) where solving stopped."""
        robot = self.robot
        problems: list[tuple[int, str]] = []
        lower, upper = robot.joint_limits()[:2]
        limited = lower < upper  # equal limits (an exporter's "none") do not limit
        q = theta @ self.T.T
        below = (q < lower - LIMIT_MARGIN) & limited
        above = (q > upper + LIMIT_MARGIN) & limited
        bad = below | above
        if np.any(bad):
            k = int(np.argmax(np.any(bad, axis=1)))
            j = int(np.argmax(bad[k]))
            unit = robot.units[j]
            side = "below its lower" if below[k, j] else "above its upper"
            problems.append((k, (
                f"trajectory: joint {robot.motor_names[j]!r} goes {side} limit at t = {times[k]:.6g} s "
                f"(s = {s[k]:.6g}, tool at {_fmt(tool[k])}): q = {q[k, j]:.6g} {unit}, allowed "
                f"[{lower[j]:.6g}, {upper[j]:.6g}] {unit}; change trajectory.start or "
                "trajectory.displacement, or the URDF's <limit>"
            )))  # fmt: skip
        low = sigma < SINGULAR_THRESHOLD
        if np.any(low):
            k = int(np.argmax(low))
            problems.append((k, (
                f"trajectory: the path passes a singularity at t = {times[k]:.6g} s (s = {s[k]:.6g}, "
                f"tool at {_fmt(tool[k])}): the smallest singular value of the {self.m}-D task Jacobian "
                f"is {sigma[k]:.3g}, allowed ≥ {SINGULAR_THRESHOLD:g} (m/rad, rad/rad); change "
                "trajectory.start or trajectory.displacement"
            )))  # fmt: skip
        if failure is not None and failure[1] == "singular":  # J Jᵀ not invertible: σ_min ≈ 0
            k = failure[0]
            problems.append((k, (
                f"trajectory: the path passes a singularity at t = {times[k]:.6g} s (s = {s[k]:.6g}, "
                f"tool at {_fmt(tool[k])}): the {self.m}-D task Jacobian is singular, allowed: smallest "
                f"singular value ≥ {SINGULAR_THRESHOLD:g} (m/rad, rad/rad); change trajectory.start or "
                "trajectory.displacement"
            )))  # fmt: skip
        elif failure is not None:
            k, why = failure
            target = self.p0 + s[k] * self.delta
            held = "" if self.m == 3 else ", orientation held,"
            problems.append((k, (
                f"trajectory: the path leaves the reachable workspace at t = {times[k]:.6g} s "
                f"(s = {s[k]:.6g}): the tool position {_fmt(target)}{held} is not reached to "
                f"{IK_TOLERANCE:g} m / rad (the inverse kinematics {why}); allowed: a line inside the "
                "workspace from the tool pose at trajectory.start"
            )))  # fmt: skip
        if problems:
            raise InputError(min(problems, key=lambda p: p[0])[1])


def _second(
    jac: np.ndarray, djac: np.ndarray, pinv: np.ndarray, rate: np.ndarray, x1: np.ndarray
) -> np.ndarray:
    """θ'' = (dJ⁺/ds) x' for stacks J, J' = dJ/ds (K, m, n), J⁺ (K, n, m) and θ' = J⁺ x' (K, n).

    dJ⁺ = −J⁺ dJ J⁺ + J⁺ J⁺ᵀ dJᵀ (I − J J⁺) + (I − J⁺ J) dJᵀ J⁺ᵀ J⁺ (constant rank; Golub and
    Pereyra). The second term vanishes when x' is in the range of J (a followable path), the third
    when J has full column rank (no redundancy).
    """
    pinv_t, djac_t = np.swapaxes(pinv, 1, 2), np.swapaxes(djac, 1, 2)

    def mv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
        return (a @ x[..., None])[..., 0]

    term1 = -mv(pinv, mv(djac, rate))
    term2 = mv(pinv, mv(pinv_t, mv(djac_t, x1 - mv(jac, rate))))  # (I − J J⁺) x' = x' − J θ'
    null = np.eye(jac.shape[2]) - pinv @ jac
    term3 = mv(null, mv(djac_t, mv(pinv_t, rate)))
    return term1 + term2 + term3


# ----------------------------------------------------------------------------- scenario factory
def _vector(name: str, value: Any, unit: str, size: int | None = None) -> np.ndarray:
    what = f"{size} numbers" if size is not None else "a list of numbers, one per motor"
    if not isinstance(value, list | tuple) or not value or (size is not None and len(value) != size):
        raise InputError(f"{name}: {value!r} is not allowed; {what} ({unit})")
    return np.array([_number(f"{name}[{i}]", v, unit) for i, v in enumerate(value)])


def cartesian_move(table: Mapping[str, Any]) -> CartesianMove:
    """The Cartesian move of a scenario's ``trajectory`` table.

    Keys: ``kind`` ("cartesian"), ``start`` (motor coordinates, rad or m, one per motor; default the
    robot's neutral configuration), ``displacement`` (3 numbers, m, base frame; required),
    ``profile`` (minimum-jerk, s-curve; default minimum-jerk), ``duration_s`` (s, default 1.0;
    minimum-jerk), ``v_max``, ``a_max``, ``j_max`` (s-curve, along the path: m/s, m/s², m/s³) and
    ``settle_s`` (accepted and ignored: the simulation adds the settling time).

    Raises InputError (one line) for an unknown key (naming it and the allowed ones) or a bad
    value. The start's length is checked against the robot by :meth:`CartesianMove.check`.
    """
    if not isinstance(table, Mapping):
        raise InputError(f"trajectory: {table!r} is not allowed; it must be a table")
    for key in table:
        if key not in CARTESIAN_KEYS:
            raise InputError(
                f"trajectory.{key}: unknown key for a cartesian move; allowed: {', '.join(CARTESIAN_KEYS)}"
            )
    top = _Table(table, "trajectory", _DEFAULTS)
    top.choice("kind", ("cartesian",))
    top.choice("profile", PROFILES)
    if "displacement" not in table:
        raise InputError("trajectory.displacement: missing; a cartesian move needs it (3 numbers, m)")
    delta = _vector("trajectory.displacement", table["displacement"], "m", 3)
    start = _vector("trajectory.start", table["start"], "rad or m") if "start" in table else None
    return CartesianMove(start, delta, _profile(top, float(np.linalg.norm(delta)), "m"))
