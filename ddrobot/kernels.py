"""The compiled kernels of the fast closed loop (numba), in one module so numba's cache of them
is invalidated together whenever any of them changes.

- Rigid-body dynamics (``mass_and_bias``): Pinocchio's kinematic tree (:class:`Tree`, built by
  :func:`ddrobot.fast_dynamics.tree_of`) evaluated by the recursive Newton–Euler algorithm.
- The plant's right-hand side (``plant_rhs``, as ``Plant.rhs``) and its RK4 step (``rk4_step``).
- One servo tick (``servo_step``, as ``ServoController.step``) on the blocks' own coefficients.
- The loop over ticks (``run_ticks``) with the encoder, computation delay, log and stop rules.

Data comes in as NamedTuples of arrays built in :mod:`ddrobot.fast_dynamics` and
:mod:`ddrobot.fast_loop`. Units: s, rad, rad/s, N m, kg m².
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

CONTINUE, FINISHED, SATURATED, DIVERGED = 0, 1, 2, 3
"""Status codes of :func:`run_ticks`."""


# columns of Tree.bodies
_ROT, _POS, _AXIS, _SCALE, _OFFSET, _MASS, _COM, _INERTIA, _BODY_COLUMNS = 0, 9, 12, 15, 16, 17, 18, 21, 30


class Tree(NamedTuple):
    """A fixed-base tree of revolute joints as plain arrays, body i = Pinocchio joint i + 1.

    Few arrays on purpose: a kernel call passes every array of its arguments separately.

    Attributes
    ----------
    links : int64 (nb, 2)
        Parent body index (-1 for the base) and index of the driving coordinate in q.
    bodies : (nb, 30)
        Per body: joint placement rotation (row-major, 9) and translation (m, 3) in the parent's
        frame (Pinocchio's ``jointPlacements``); unit joint axis (3); scaling and offset (rad) of
        q_joint = scaling · q[index] + offset (1, 0 except for mimic joints); mass (kg); centre of
        mass in the joint frame (m, 3); rotational inertia about it (kg m², row-major, 9).
    motor : (n, n + 1)
        T with q = T θ (motor coordinates), then the rotor inertia per motor (kg m²).
    gravity : (3,)
        Gravity in the base frame, m/s².
    """

    links: np.ndarray
    bodies: np.ndarray
    motor: np.ndarray
    gravity: np.ndarray


@nb.njit(cache=True, inline="always")
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(cache=True, inline="always")
def _to_child(frame: np.ndarray, i: int, x0: float, x1: float, x2: float) -> tuple[float, float, float]:
    """rᵀ x with r = frame[i, 0:9] (row-major): a parent-frame vector in body i's frame."""
    return (
        frame[i, 0] * x0 + frame[i, 3] * x1 + frame[i, 6] * x2,
        frame[i, 1] * x0 + frame[i, 4] * x1 + frame[i, 7] * x2,
        frame[i, 2] * x0 + frame[i, 5] * x1 + frame[i, 8] * x2,
    )


@nb.njit(cache=True, inline="always")
def _add(x: tuple[float, float, float], y0: float, y1: float, y2: float) -> tuple[float, float, float]:
    return x[0] + y0, x[1] + y1, x[2] + y2


@nb.njit(cache=True, inline="always")
def _kinematics(tree: Tree, q: np.ndarray, body: np.ndarray) -> None:
    """body[i, 0:9] = placement rotation · exp(axis · q_i): body i's axes in its parent's frame."""
    bodies, links = tree.bodies, tree.links
    for i in range(links.shape[0]):
        angle = bodies[i, _SCALE] * q[links[i, 1]] + bodies[i, _OFFSET]
        c, s = np.cos(angle), np.sin(angle)
        ux, uy, uz = bodies[i, _AXIS], bodies[i, _AXIS + 1], bodies[i, _AXIS + 2]
        t = 1.0 - c
        r00, r01, r02 = c + ux * ux * t, ux * uy * t - uz * s, ux * uz * t + uy * s
        r10, r11, r12 = uy * ux * t + uz * s, c + uy * uy * t, uy * uz * t - ux * s
        r20, r21, r22 = uz * ux * t - uy * s, uz * uy * t + ux * s, c + uz * uz * t
        for r in range(3):
            p0, p1, p2 = (
                bodies[i, _ROT + 3 * r],
                bodies[i, _ROT + 3 * r + 1],
                bodies[i, _ROT + 3 * r + 2],
            )
            body[i, 3 * r] = p0 * r00 + p1 * r10 + p2 * r20
            body[i, 3 * r + 1] = p0 * r01 + p1 * r11 + p2 * r21
            body[i, 3 * r + 2] = p0 * r02 + p1 * r12 + p2 * r22


@nb.njit(cache=True, inline="always")
def _rnea(tree: Tree, v: np.ndarray, gravity: bool, tau: np.ndarray, body: np.ndarray) -> None:
    """tau = C(q, v) v (+ g(q)): RNEA at zero acceleration in Pinocchio's joint coordinates.

    ``body[i]`` holds the rotation from :func:`_kinematics` (0:9), then angular velocity ω,
    linear velocity, angular and linear acceleration (9:21), reused as the body force (linear,
    angular) in 9:15 on the way back.
    """
    bodies, links = tree.bodies, tree.links
    nb_ = links.shape[0]
    for k in range(len(tau)):
        tau[k] = 0.0
    for i in range(nb_):
        p = links[i, 0]
        t0, t1, t2 = bodies[i, _POS], bodies[i, _POS + 1], bodies[i, _POS + 2]
        if p < 0:
            w0 = w1 = w2 = v0 = v1 = v2 = al0 = al1 = al2 = 0.0
            if gravity:
                a0, a1, a2 = -tree.gravity[0], -tree.gravity[1], -tree.gravity[2]
            else:
                a0 = a1 = a2 = 0.0
        else:
            w0, w1, w2 = body[p, 9], body[p, 10], body[p, 11]
            c0, c1, c2 = _cross(w0, w1, w2, t0, t1, t2)
            v0, v1, v2 = body[p, 12] + c0, body[p, 13] + c1, body[p, 14] + c2
            al0, al1, al2 = body[p, 15], body[p, 16], body[p, 17]
            c0, c1, c2 = _cross(al0, al1, al2, t0, t1, t2)
            a0, a1, a2 = body[p, 18] + c0, body[p, 19] + c1, body[p, 20] + c2
        qd = bodies[i, _SCALE] * v[links[i, 1]]
        sx, sy, sz = (
            bodies[i, _AXIS] * qd,
            bodies[i, _AXIS + 1] * qd,
            bodies[i, _AXIS + 2] * qd,
        )
        # into the child frame (x_child = rᵀ x_parent), plus the joint's motion S q̇
        w0, w1, w2 = _add(_to_child(body, i, w0, w1, w2), sx, sy, sz)
        v0, v1, v2 = _to_child(body, i, v0, v1, v2)
        c0, c1, c2 = _cross(w0, w1, w2, sx, sy, sz)  # v × S q̇, angular part
        al0, al1, al2 = _add(_to_child(body, i, al0, al1, al2), c0, c1, c2)
        c0, c1, c2 = _cross(v0, v1, v2, sx, sy, sz)  # linear part
        a0, a1, a2 = _add(_to_child(body, i, a0, a1, a2), c0, c1, c2)
        body[i, 9], body[i, 10], body[i, 11], body[i, 12], body[i, 13], body[i, 14] = w0, w1, w2, v0, v1, v2
        body[i, 15], body[i, 16], body[i, 17], body[i, 18], body[i, 19], body[i, 20] = (
            al0,
            al1,
            al2,
            a0,
            a1,
            a2,
        )
    for i in range(nb_):  # body forces f = I a + v ×* I v, stored as (linear, angular) in 9:15
        m = bodies[i, _MASS]
        cx, cy, cz = bodies[i, _COM], bodies[i, _COM + 1], bodies[i, _COM + 2]
        w0, w1, w2, vl0, vl1, vl2 = (
            body[i, 9],
            body[i, 10],
            body[i, 11],
            body[i, 12],
            body[i, 13],
            body[i, 14],
        )
        al0, al1, al2, a0, a1, a2 = (
            body[i, 15],
            body[i, 16],
            body[i, 17],
            body[i, 18],
            body[i, 19],
            body[i, 20],
        )
        c0, c1, c2 = _cross(w0, w1, w2, cx, cy, cz)
        h0, h1, h2 = m * (vl0 + c0), m * (vl1 + c1), m * (vl2 + c2)  # linear momentum
        c0, c1, c2 = _cross(cx, cy, cz, h0, h1, h2)
        ic = _INERTIA
        g0 = (
            bodies[i, ic] * w0 + bodies[i, ic + 1] * w1 + bodies[i, ic + 2] * w2 + c0
        )  # angular momentum about the origin
        g1 = bodies[i, ic + 3] * w0 + bodies[i, ic + 4] * w1 + bodies[i, ic + 5] * w2 + c1
        g2 = bodies[i, ic + 6] * w0 + bodies[i, ic + 7] * w1 + bodies[i, ic + 8] * w2 + c2
        c0, c1, c2 = _cross(al0, al1, al2, cx, cy, cz)
        f0, f1, f2 = m * (a0 + c0), m * (a1 + c1), m * (a2 + c2)
        c0, c1, c2 = _cross(cx, cy, cz, f0, f1, f2)
        n0 = bodies[i, ic] * al0 + bodies[i, ic + 1] * al1 + bodies[i, ic + 2] * al2 + c0
        n1 = bodies[i, ic + 3] * al0 + bodies[i, ic + 4] * al1 + bodies[i, ic + 5] * al2 + c1
        n2 = bodies[i, ic + 6] * al0 + bodies[i, ic + 7] * al1 + bodies[i, ic + 8] * al2 + c2
        c0, c1, c2 = _cross(w0, w1, w2, h0, h1, h2)
        d0, d1, d2 = _cross(w0, w1, w2, g0, g1, g2)
        e0, e1, e2 = _cross(vl0, vl1, vl2, h0, h1, h2)
        body[i, 9], body[i, 10], body[i, 11] = f0 + c0, f1 + c1, f2 + c2
        body[i, 12], body[i, 13], body[i, 14] = n0 + d0 + e0, n1 + d1 + e1, n2 + d2 + e2
    _backward(tree, body, 9, tau)


@nb.njit(cache=True, inline="always")
def _backward(tree: Tree, body: np.ndarray, col: int, tau: np.ndarray) -> None:
    """Backward pass of RNEA: project each body force (body[i, col:col+6], linear then angular)
    on its joint axis into tau and add it, moved to the parent's frame, to the parent's force."""
    bodies, links = tree.bodies, tree.links
    for i in range(links.shape[0] - 1, -1, -1):
        f0, f1, f2 = body[i, col], body[i, col + 1], body[i, col + 2]
        n0, n1, n2 = body[i, col + 3], body[i, col + 4], body[i, col + 5]
        tau[links[i, 1]] += bodies[i, _SCALE] * (
            bodies[i, _AXIS] * n0 + bodies[i, _AXIS + 1] * n1 + bodies[i, _AXIS + 2] * n2
        )
        p = links[i, 0]
        if p >= 0:
            pf0 = body[i, 0] * f0 + body[i, 1] * f1 + body[i, 2] * f2
            pf1 = body[i, 3] * f0 + body[i, 4] * f1 + body[i, 5] * f2
            pf2 = body[i, 6] * f0 + body[i, 7] * f1 + body[i, 8] * f2
            c0, c1, c2 = _cross(
                bodies[i, _POS], bodies[i, _POS + 1], bodies[i, _POS + 2], pf0, pf1, pf2
            )
            body[p, col] += pf0
            body[p, col + 1] += pf1
            body[p, col + 2] += pf2
            body[p, col + 3] += body[i, 0] * n0 + body[i, 1] * n1 + body[i, 2] * n2 + c0
            body[p, col + 4] += body[i, 3] * n0 + body[i, 4] * n1 + body[i, 5] * n2 + c1
            body[p, col + 5] += body[i, 6] * n0 + body[i, 7] * n1 + body[i, 8] * n2 + c2


@nb.njit(cache=True, inline="always")
def _mass_q(tree: Tree, m_q: np.ndarray, body: np.ndarray, column: np.ndarray, buffer: np.ndarray) -> None:
    """Joint-space inertia M_q, column j = RNEA at v = 0, q̈ = e_j, no gravity.

    ``column[i]`` (21 wide, rotation copied from ``body``) holds body i's angular and linear
    acceleration (9:15) for the column being computed, then its force (15:21).
    """
    bodies, links = tree.bodies, tree.links
    nb_, nv = links.shape[0], m_q.shape[0]
    for i in range(nb_):
        for k in range(9):
            column[i, k] = body[i, k]
    for j in range(nv):
        for i in range(nb_):
            p = links[i, 0]
            if p < 0:
                al0 = al1 = al2 = a0 = a1 = a2 = 0.0
            else:
                al0, al1, al2 = column[p, 9], column[p, 10], column[p, 11]
                c0, c1, c2 = _cross(
                    al0, al1, al2, bodies[i, _POS], bodies[i, _POS + 1], bodies[i, _POS + 2]
                )
                a0, a1, a2 = column[p, 12] + c0, column[p, 13] + c1, column[p, 14] + c2
                al0, al1, al2 = _to_child(column, i, al0, al1, al2)
                a0, a1, a2 = _to_child(column, i, a0, a1, a2)
            if links[i, 1] == j:
                g = bodies[i, _SCALE]
                al0, al1, al2 = (
                    al0 + bodies[i, _AXIS] * g,
                    al1 + bodies[i, _AXIS + 1] * g,
                    al2 + bodies[i, _AXIS + 2] * g,
                )
            column[i, 9], column[i, 10], column[i, 11], column[i, 12], column[i, 13], column[i, 14] = (
                al0,
                al1,
                al2,
                a0,
                a1,
                a2,
            )
            m = bodies[i, _MASS]  # f = I a
            cx, cy, cz = bodies[i, _COM], bodies[i, _COM + 1], bodies[i, _COM + 2]
            c0, c1, c2 = _cross(al0, al1, al2, cx, cy, cz)
            f0, f1, f2 = m * (a0 + c0), m * (a1 + c1), m * (a2 + c2)
            c0, c1, c2 = _cross(cx, cy, cz, f0, f1, f2)
            ic = _INERTIA
            column[i, 15], column[i, 16], column[i, 17] = f0, f1, f2
            column[i, 18] = (
                bodies[i, ic] * al0 + bodies[i, ic + 1] * al1 + bodies[i, ic + 2] * al2 + c0
            )
            column[i, 19] = (
                bodies[i, ic + 3] * al0
                + bodies[i, ic + 4] * al1
                + bodies[i, ic + 5] * al2
                + c1
            )
            column[i, 20] = (
                bodies[i, ic + 6] * al0
                + bodies[i, ic + 7] * al1
                + bodies[i, ic + 8] * al2
                + c2
            )
        for k in range(nv):
            buffer[k] = 0.0
        _backward(tree, column, 15, buffer)
        for k in range(nv):
            m_q[k, j] = buffer[k]


class Work(NamedTuple):
    """Scratch arrays of :func:`mass_and_bias` (one per caller)."""

    body: np.ndarray  # (nb, 21): rotation, velocities, accelerations / forces
    column: np.ndarray  # (nb, 21): the same for one column of M
    vectors: np.ndarray  # (4 + nv, nv): q, v, nle, M_q column buffer, then M_q


@nb.njit(cache=True)
def workspace(tree: Tree) -> Work:
    """Scratch space for :func:`mass_and_bias`."""
    nb_, n = tree.links.shape[0], tree.motor.shape[0]
    return Work(np.zeros((nb_, 21)), np.zeros((nb_, 21)), np.zeros((4 + n, n)))


@nb.njit(cache=True)
def mass_and_bias(
    tree: Tree,
    theta: np.ndarray,
    dtheta: np.ndarray,
    gravity: bool,
    m_out: np.ndarray,
    h_out: np.ndarray,
    work: Work,
) -> None:
    """M(θ) (kg m², rotors included) and h(θ, θ̇) (+ g(θ) with ``gravity``) (N m), motor coordinates.

    The same quantities as :meth:`RobotModel.dynamics` (``gravity=True``) or
    :meth:`RobotModel.mass_matrix` and :meth:`RobotModel.bias` (``gravity=False``):
    M = Tᵀ M_q(Tθ) T + diag(J_rotor), h = Tᵀ nle(Tθ, Tθ̇). ``work`` comes from :func:`workspace`.
    """
    n = len(theta)
    tmap, vec = tree.motor, work.vectors
    q, v, nle, m_q = vec[0], vec[1], vec[2], vec[4:]
    for r in range(n):
        acc_q = 0.0
        acc_v = 0.0
        for c in range(n):
            acc_q += tmap[r, c] * theta[c]
            acc_v += tmap[r, c] * dtheta[c]
        q[r] = acc_q
        v[r] = acc_v
    _kinematics(tree, q, work.body)
    _rnea(tree, v, gravity, nle, work.body)
    _mass_q(tree, m_q, work.body, work.column, vec[3])
    for r in range(n):
        acc = 0.0
        for c in range(n):
            acc += tmap[c, r] * nle[c]
        h_out[r] = acc
        for j in range(n):
            acc = 0.0
            for a in range(n):
                for b in range(n):
                    acc += tmap[a, r] * m_q[a, b] * tmap[b, j]
            m_out[r, j] = acc + (tmap[r, n] if r == j else 0.0)


class PlantKernel(NamedTuple):
    """A :class:`~ddrobot.plant.Plant` as kernel data (absent terms have zero coefficients)."""

    tree: Tree  # link side (flexible) or the whole arm with rotors (rigid)
    flexible: bool
    n_mech: int
    stiffness: np.ndarray  # N m/rad
    damping: np.ndarray  # N m s/rad
    rotor_inertia: np.ndarray  # kg m² (flexible drive)
    friction: bool
    coulomb: np.ndarray  # N m
    viscous: np.ndarray  # N m s/rad
    smoothing: float  # rad/s
    ripple: bool
    ripple_amplitude: np.ndarray  # N m
    ripple_cycles: float  # per rev
    load: bool
    load_step: np.ndarray  # N m
    load_start: float  # s
    load_sine: np.ndarray  # N m
    load_frequency: float  # rad/s
    lag: float  # current-loop time constant, s (0 = none)
    limit: np.ndarray  # N m (inf = none)


class ServoKernel(NamedTuple):
    """A :class:`~controllers.ServoController` as kernel data: its blocks' discrete coefficients."""

    tree: Tree  # the controller's model
    estimator: np.ndarray  # (m, nx + ny, nx + 2): [Ad Bd; Cd Dd] of the combined estimators
    nx: int
    select: int  # output column of the fed-back estimate
    notch: bool
    dob: bool
    dob_system: np.ndarray  # (m, 2, 3), or (1, 2, 3) zeros without DOB
    kp: np.ndarray  # 1/s²
    kd: np.ndarray  # 1/s
    limit: np.ndarray  # N m (inf = none)


# ------------------------------------------------------------------------------------------ kernels
@nb.njit(cache=True)
def _solve(m: np.ndarray, b: np.ndarray, out: np.ndarray, work: np.ndarray) -> None:
    """out = M⁻¹ b for a symmetric positive-definite M (closed form for 2×2, as Plant.rhs)."""
    n = len(b)
    if n == 2:
        a, bb, c, d = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
        det = a * d - bb * c
        b0, b1 = b[0], b[1]
        out[0] = (d * b0 - bb * b1) / det
        out[1] = (a * b1 - c * b0) / det
        return
    lu = work[: n * n].reshape((n, n))  # Cholesky factor, lower
    for i in range(n):
        for j in range(i + 1):
            acc = m[i, j]
            for k in range(j):
                acc -= lu[i, k] * lu[j, k]
            lu[i, j] = math.sqrt(acc) if i == j else acc / lu[j, j]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= lu[i, k] * out[k]
        out[i] = acc / lu[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n):
            acc -= lu[k, i] * out[k]
        out[i] = acc / lu[i, i]


@nb.njit(cache=True)
def plant_rhs(
    pk: PlantKernel,
    t: float,
    y: np.ndarray,
    command: np.ndarray,
    dy: np.ndarray,
    w: np.ndarray,
    dw: np.ndarray,
) -> None:
    """dy/dt of the plant (Plant.rhs) with the clipped torque command held; ``w`` from workspace."""
    n = len(command)
    mass = w[: n * n].reshape((n, n))
    nle = w[n * n : n * n + n]
    force = w[n * n + n : n * n + 2 * n]
    acc = w[n * n + 2 * n : n * n + 3 * n]
    solve_work = w[n * n + 3 * n : 2 * n * n + 3 * n]
    fl = pk.flexible
    vel0 = 2 * n if fl else n  # rotor velocity
    for i in range(n):
        tau = y[pk.n_mech + i] if pk.lag > 0 else command[i]
        if pk.ripple:
            tau = tau + pk.ripple_amplitude[i] * math.sin(pk.ripple_cycles * y[i])
        if pk.friction:
            wr = y[vel0 + i]
            tau = tau - (pk.coulomb[i] * math.tanh(wr / pk.smoothing) + pk.viscous[i] * wr)
        load = 0.0
        if pk.load and t >= pk.load_start:
            load = pk.load_step[i] + pk.load_sine[i] * math.sin(pk.load_frequency * (t - pk.load_start))
        if fl:
            spring = (
                pk.stiffness[i] * y[i] - pk.stiffness[i] * y[n + i]
                + pk.damping[i] * y[2 * n + i] - pk.damping[i] * y[3 * n + i]
            )  # fmt: skip
            dy[2 * n + i] = (tau - spring) / pk.rotor_inertia[i]
            force[i] = spring + load
        else:
            force[i] = tau + load
    if fl:
        mass_and_bias(pk.tree, y[n : 2 * n], y[3 * n : 4 * n], True, mass, nle, dw)
    else:
        mass_and_bias(pk.tree, y[:n], y[n : 2 * n], True, mass, nle, dw)
    for i in range(n):
        force[i] -= nle[i]
    _solve(mass, force, acc, solve_work)
    for i in range(n):
        if fl:
            dy[i] = y[2 * n + i]
            dy[n + i] = y[3 * n + i]
            dy[3 * n + i] = acc[i]
        else:
            dy[i] = y[n + i]
            dy[n + i] = acc[i]
        if pk.lag > 0:
            dy[pk.n_mech + i] = (command[i] - y[pk.n_mech + i]) / pk.lag


@nb.njit(cache=True)
def rk4_step(
    pk: PlantKernel, t: float, y: np.ndarray, command: np.ndarray, dt: float, substeps: int,
    stages: np.ndarray, w: np.ndarray, dw: np.ndarray,
) -> None:  # fmt: skip
    """Advance y in place over [t, t + dt] by ``substeps`` classical RK4 steps (Stepper "rk4").

    ``stages[0]`` must hold dy/dt at (t, y) on entry (the loop has computed it for its log).
    """
    h = dt / substeps
    k1, k2, k3, k4, tmp = stages[0], stages[1], stages[2], stages[3], stages[4]
    ns = len(y)
    for s in range(substeps):
        ts = t + s * h
        if s > 0:
            plant_rhs(pk, ts, y, command, k1, w, dw)
        for j in range(ns):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        plant_rhs(pk, ts + 0.5 * h, tmp, command, k2, w, dw)
        for j in range(ns):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        plant_rhs(pk, ts + 0.5 * h, tmp, command, k3, w, dw)
        for j in range(ns):
            tmp[j] = y[j] + h * k3[j]
        plant_rhs(pk, ts + h, tmp, command, k4, w, dw)
        for j in range(ns):
            y[j] = y[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@nb.njit(cache=True)
def _lti_step(system: np.ndarray, buf: np.ndarray, nx: int, out: np.ndarray) -> None:
    """One step of per-channel [Ad Bd; Cd Dd] on buf = [x, u] (x updated; outputs in out)."""
    rows, cols = system.shape[1], system.shape[2]
    for c in range(buf.shape[0]):
        s = system[c if system.shape[0] > 1 else 0]
        for r in range(rows):
            acc = 0.0
            for k in range(cols):
                acc += s[r, k] * buf[c, k]
            out[c, r] = acc
        for r in range(nx):
            buf[c, r] = out[c, r]


@nb.njit(cache=True)
def servo_step(
    sk: ServoKernel, est: np.ndarray, dob: np.ndarray, v_prev: np.ndarray, theta: np.ndarray,
    theta_r: np.ndarray, dtheta_r: np.ndarray, ddtheta_r: np.ndarray,
    estimates: np.ndarray, tau: np.ndarray, d_hat: np.ndarray, saturated: np.ndarray,
    w: np.ndarray, dw: np.ndarray,
) -> None:  # fmt: skip
    """One ServoController.step: estimators, disturbance observer, computed torque, saturation.

    ``est``/``dob`` are the [x, u] buffers of the combined estimator and the DOB; ``v_prev`` (in:
    previous v, out: this tick's v); ``estimates`` (n, ny) the estimator outputs.
    """
    n = len(theta)
    nx = sk.nx
    out = w[: n * sk.estimator.shape[1]].reshape((n, sk.estimator.shape[1]))
    base = n * sk.estimator.shape[1]
    mass = w[base : base + n * n].reshape((n, n))
    bias = w[base + n * n : base + n * n + n]
    v = w[base + n * n + n : base + n * n + 2 * n]
    vel = w[base + n * n + 2 * n : base + n * n + 3 * n]
    dob_out = w[base + n * n + 3 * n : base + n * n + 5 * n].reshape((n, 2))
    rhs = w[base + n * n + 5 * n : base + n * n + 6 * n]
    solve_work = w[base + n * n + 6 * n : base + 2 * n * n + 6 * n]
    for i in range(n):
        est[i, nx] = theta[i]
        est[i, nx + 1] = v_prev[i]
    _lti_step(sk.estimator, est, nx, out)
    for i in range(n):
        for j in range(out.shape[1] - nx):
            estimates[i, j] = out[i, nx + j]
        vel[i] = out[i, nx + sk.select]
        v[i] = ddtheta_r[i] + sk.kp[i] * (theta_r[i] - theta[i]) + sk.kd[i] * (dtheta_r[i] - vel[i])
    if sk.dob:
        for i in range(n):
            dob[i, 1] = vel[i]
            dob[i, 2] = v_prev[i]
        _lti_step(sk.dob_system, dob, 1, dob_out)
        for i in range(n):
            d_hat[i] = dob_out[i, 1]
            v[i] = v[i] - d_hat[i]
    else:
        for i in range(n):
            d_hat[i] = 0.0
    mass_and_bias(sk.tree, theta, vel, False, mass, bias, dw)
    any_saturated = False
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += mass[i, k] * v[k]
        tau[i] = acc + bias[i]
        saturated[i] = abs(tau[i]) > sk.limit[i]
        any_saturated = any_saturated or saturated[i]
    if any_saturated:
        for i in range(n):
            tau[i] = min(max(tau[i], -sk.limit[i]), sk.limit[i])
            rhs[i] = tau[i] - bias[i]
        _solve(mass, rhs, v, solve_work)
    for i in range(n):
        v_prev[i] = v[i]


@nb.njit(cache=True)
def run_ticks(
    k0: int, k1: int, dt: float, substeps: int, delay: int, pk: PlantKernel, sk: ServoKernel,
    resolution: float, noise_counts: float, noise: np.ndarray,
    ref_theta: np.ndarray, ref_dtheta: np.ndarray, ref_ddtheta: np.ndarray,
    y: np.ndarray, est: np.ndarray, dob: np.ndarray, v_prev: np.ndarray, pending: np.ndarray,
    max_velocity: float, max_twist: float, stop_on_saturation: bool,
    log: np.ndarray, saturated_log: np.ndarray,
) -> tuple[int, int, float]:  # fmt: skip
    """Run ticks k0 … k1 − 1 (or until a stop rule); returns (ticks done, status, event time s).

    Status: CONTINUE, FINISHED (the last tick of ``ref_theta`` logged), SATURATED (stopped at the
    first clipped torque), DIVERGED (non-finite state, rotor too fast or twist too large).
    """
    n = len(v_prev)
    n_ticks = ref_theta.shape[0]
    ns = len(y)
    ny = sk.estimator.shape[1] - sk.nx
    w = np.zeros(8 * n * n + 16 * n + sk.estimator.shape[1] * n)
    dw = workspace(pk.tree) if pk.tree.links.shape[0] >= sk.tree.links.shape[0] else workspace(sk.tree)
    stages = np.zeros((5, ns))
    dy = stages[0]
    theta = np.zeros(n)
    tau_cmd = np.zeros(n)
    tau = np.zeros(n)
    d_hat = np.zeros(n)
    sat = np.zeros(n, dtype=np.bool_)
    estimates = np.zeros((n, ny))
    vel0 = 2 * n if pk.flexible else n
    link0 = n if pk.flexible else 0
    for k in range(k0, k1):
        t = k * dt
        for i in range(n):  # the encoder (Encoder.read)
            if resolution > 0:
                counts = y[i] / resolution
                if noise_counts > 0:
                    counts = counts + noise_counts * noise[k, i]
                theta[i] = np.rint(counts) * resolution
            else:
                theta[i] = y[i]
        servo_step(
            sk, est, dob, v_prev, theta, ref_theta[k], ref_dtheta[k], ref_ddtheta[k],
            estimates, tau_cmd, d_hat, sat, w, dw,
        )  # fmt: skip
        slot = k % (delay + 1)  # the computation delay: a ring of delay + 1 commands
        for i in range(n):
            pending[slot, i] = tau_cmd[i]
        out_slot = (k + 1) % (delay + 1) if delay > 0 else slot
        for i in range(n):
            tau[i] = min(max(pending[out_slot, i], -pk.limit[i]), pk.limit[i]) if k >= delay else 0.0
        plant_rhs(pk, t, y, tau, dy, w, dw)
        for i in range(n):
            log[0, k, i] = y[i]
            log[1, k, i] = y[vel0 + i]
            log[2, k, i] = y[link0 + i]
            log[3, k, i] = y[vel0 + n + i] if pk.flexible else y[n + i]
            log[4, k, i] = theta[i]
            for j in range(4):
                log[5 + j, k, i] = estimates[i, j]
            log[9, k, i] = estimates[i, 4] if sk.notch else np.nan
            log[10, k, i] = estimates[i, sk.select]
            log[11, k, i] = v_prev[i]
            log[12, k, i] = d_hat[i]
            log[13, k, i] = tau_cmd[i]
            log[14, k, i] = y[pk.n_mech + i] if pk.lag > 0 else tau[i]
            log[15, k, i] = dy[3 * n + i] if pk.flexible else dy[n + i]
            saturated_log[k, i] = sat[i]
        if k == n_ticks - 1:
            return k + 1 - k0, FINISHED, t
        if stop_on_saturation:
            for i in range(n):
                if sat[i]:
                    return k + 1 - k0, SATURATED, t
        rk4_step(pk, t, y, tau, dt, substeps, stages, w, dw)
        bad = False
        for j in range(ns):
            bad = bad or not np.isfinite(y[j])
        for i in range(n):
            bad = bad or abs(y[vel0 + i]) > max_velocity or abs(y[i] - y[link0 + i]) > max_twist
        if bad:
            return k + 1 - k0, DIVERGED, t + dt
    return k1 - k0, CONTINUE, (k1 - 1) * dt
