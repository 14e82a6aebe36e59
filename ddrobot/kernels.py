"""The compiled kernels of the fast closed loop (numba), in one module so numba's cache of them
is invalidated together whenever any of them changes.

- Rigid-body dynamics (``mass_and_bias``): Pinocchio's kinematic tree (:class:`Tree`, built by
  :func:`ddrobot.fast_dynamics.tree_of`) evaluated by the recursive Newton–Euler algorithm.
- The plant's right-hand side (``plant_rhs``, as ``Plant.rhs``) and its RK4 step (``rk4_step``).
- One servo tick (``servo_step``, as ``ServoController.step``) on the blocks' own coefficients.
- The loop over ticks (``run_ticks``) with the encoder, computation delay, log and stop rules.

Data comes in as NamedTuples of arrays built in :mod:`ddrobot.fast_dynamics` and
:mod:`ddrobot.fast_loop`. Units: s, rad, rad/s, N m, kg m² for revolute joints; a prismatic
joint's position, rate and force are in m, m/s and N (its rows and columns of M in kg m or kg).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = [
    "PLANT_MOTOR",
    "PLANT_ROWS",
    "PlantKernel",
    "ServoKernel",
    "Tree",
    "frame_origins",
    "mass_and_bias",
    "nonzero_columns",
    "run_ticks",
    "servo_replay",
    "workspace",
]

CONTINUE, FINISHED, SATURATED, DIVERGED = 0, 1, 2, 3
"""Status codes of :func:`run_ticks`."""

# No kernel asks numba to inline another (inline="always"): LLVM inlines what pays at run time,
# and numba's own inlining of the helpers and tree walks made the first compile 67 s against
# 24 s without it, for the same run time (the paper run 33.5 ms either way, best of 9).
# The per-stage kernels only index arrays that their callers own and never allocate, so they are
# compiled without numba's reference counting (NRT): with it, every call increfs and decrefs each
# array argument (two out-of-line atomic calls per array), which measured 40 % of a plant
# right-hand side. ``run_ticks`` allocates the arrays and keeps NRT.
HOT = {"cache": True, "_nrt": False}


# columns of Tree.bodies
_ROT, _POS, _AXIS, _SCALE, _OFFSET, _MASS, _COM, _INERTIA = 0, 9, 12, 15, 16, 17, 18, 21
_KIND, _BODY_COLUMNS = 30, 31
_REVOLUTE, _PRISMATIC = 0.0, 1.0  # values of Tree.bodies[:, _KIND]
# columns of Work.body: rotation (0:9), velocities and accelerations / forces (9:21), then the
# body's origin in its parent's frame (the placement's translation, plus the prismatic offset)
_ORIGIN, _WORK_COLUMNS = 21, 24


class Tree(NamedTuple):
    """A fixed-base tree of revolute and prismatic joints as plain arrays, body i = Pinocchio
    joint i + 1.

    Few arrays on purpose: a kernel call passes every array of its arguments separately.

    Attributes
    ----------
    links : int64 (nb, 2)
        Parent body index (-1 for the base) and index of the driving coordinate in q.
    bodies : (nb, 31)
        Per body: joint placement rotation (row-major, 9) and translation (m, 3) in the parent's
        frame (Pinocchio's ``jointPlacements``); unit joint axis (3); scaling and offset of
        q_joint = scaling · q[index] + offset (1, 0 except for mimic joints; the offset in rad for
        a revolute joint, m for a prismatic one); mass (kg); centre of mass in the joint frame
        (m, 3); rotational inertia about it (kg m², row-major, 9); the joint's kind
        (``_REVOLUTE`` 0: rotation about the axis, q in rad; ``_PRISMATIC`` 1: translation along
        it, q in m).
    motor : (n, n + 1)
        T with q = T θ (motor coordinates), then the rotor inertia per motor (kg m²).
    gravity : (3,)
        Gravity in the base frame, m/s².
    """

    links: np.ndarray
    bodies: np.ndarray
    motor: np.ndarray
    gravity: np.ndarray


@nb.njit(**HOT)
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(**HOT)
def _to_child(frame: np.ndarray, i: int, x0: float, x1: float, x2: float) -> tuple[float, float, float]:
    """rᵀ x with r = frame[i, 0:9] (row-major): a parent-frame vector in body i's frame."""
    return (
        frame[i, 0] * x0 + frame[i, 3] * x1 + frame[i, 6] * x2,
        frame[i, 1] * x0 + frame[i, 4] * x1 + frame[i, 7] * x2,
        frame[i, 2] * x0 + frame[i, 5] * x1 + frame[i, 8] * x2,
    )


@nb.njit(**HOT)
def _add(x: tuple[float, float, float], y0: float, y1: float, y2: float) -> tuple[float, float, float]:
    return x[0] + y0, x[1] + y1, x[2] + y2


@nb.njit(**HOT)
def _kinematics(tree: Tree, vec: np.ndarray, body: np.ndarray) -> None:
    """body i's axes in its parent's frame, body[i, 0:9], and its origin there, body[i, _ORIGIN:],
    with q = vec[_Q]: placement rotation · exp(axis · q_i) and the placement's translation for a
    revolute joint (q_i in rad); the placement rotation and translation + rotation · axis q_i for
    a prismatic one (q_i in m)."""
    bodies, links = tree.bodies, tree.links
    for i in range(links.shape[0]):
        if bodies[i, _KIND] == _PRISMATIC:
            shift = bodies[i, _SCALE] * vec[_Q, links[i, 1]] + bodies[i, _OFFSET]
            ux, uy, uz = bodies[i, _AXIS], bodies[i, _AXIS + 1], bodies[i, _AXIS + 2]
            for r in range(3):
                p0, p1, p2 = (
                    bodies[i, _ROT + 3 * r],
                    bodies[i, _ROT + 3 * r + 1],
                    bodies[i, _ROT + 3 * r + 2],
                )
                body[i, 3 * r], body[i, 3 * r + 1], body[i, 3 * r + 2] = p0, p1, p2
                body[i, _ORIGIN + r] = bodies[i, _POS + r] + shift * (p0 * ux + p1 * uy + p2 * uz)
            continue
        body[i, _ORIGIN], body[i, _ORIGIN + 1], body[i, _ORIGIN + 2] = (
            bodies[i, _POS],
            bodies[i, _POS + 1],
            bodies[i, _POS + 2],
        )
        angle = bodies[i, _SCALE] * vec[_Q, links[i, 1]] + bodies[i, _OFFSET]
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


@nb.njit(**HOT)
def _rnea(tree: Tree, vec: np.ndarray, gravity: bool, body: np.ndarray) -> None:
    """vec[_NLE] = C(q, v) v (+ g(q)), v = vec[_V]: RNEA at zero acceleration, joint coordinates
    (N m at a revolute joint, N at a prismatic one).

    ``body[i]`` holds the rotation from :func:`_kinematics` (0:9), then angular velocity ω,
    linear velocity, angular and linear acceleration (9:21), reused as the body force (linear,
    angular) in 9:15 on the way back, and the origin from :func:`_kinematics` (``_ORIGIN``).
    """
    bodies, links = tree.bodies, tree.links
    nb_ = links.shape[0]
    for k in range(vec.shape[1]):
        vec[_NLE, k] = 0.0
    for i in range(nb_):
        p = links[i, 0]
        t0, t1, t2 = body[i, _ORIGIN], body[i, _ORIGIN + 1], body[i, _ORIGIN + 2]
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
        qd = bodies[i, _SCALE] * vec[_V, links[i, 1]]
        sx, sy, sz = (
            bodies[i, _AXIS] * qd,
            bodies[i, _AXIS + 1] * qd,
            bodies[i, _AXIS + 2] * qd,
        )
        # into the child frame (x_child = rᵀ x_parent), plus the joint's motion S q̇
        if bodies[i, _KIND] == _PRISMATIC:  # S q̇ = (linear s, angular 0)
            w0, w1, w2 = _to_child(body, i, w0, w1, w2)
            v0, v1, v2 = _add(_to_child(body, i, v0, v1, v2), sx, sy, sz)
            al0, al1, al2 = _to_child(body, i, al0, al1, al2)  # v × S q̇: angular part 0,
            c0, c1, c2 = _cross(w0, w1, w2, sx, sy, sz)  # linear part ω × s
            a0, a1, a2 = _add(_to_child(body, i, a0, a1, a2), c0, c1, c2)
        else:  # S q̇ = (linear 0, angular s)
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
    _backward(tree, body, 9, vec, _NLE)


@nb.njit(**HOT)
def _backward(tree: Tree, body: np.ndarray, col: int, out: np.ndarray, row: int) -> None:
    """Backward pass of RNEA: project each body force (body[i, col:col+6], linear then angular)
    on its joint's motion (the torque about a revolute axis, N m; the force along a prismatic one,
    N) into out[row] and add it, moved to the parent's frame, to the parent's force."""
    bodies, links = tree.bodies, tree.links
    for i in range(links.shape[0] - 1, -1, -1):
        f0, f1, f2 = body[i, col], body[i, col + 1], body[i, col + 2]
        n0, n1, n2 = body[i, col + 3], body[i, col + 4], body[i, col + 5]
        if bodies[i, _KIND] == _PRISMATIC:
            out[row, links[i, 1]] += bodies[i, _SCALE] * (
                bodies[i, _AXIS] * f0 + bodies[i, _AXIS + 1] * f1 + bodies[i, _AXIS + 2] * f2
            )
        else:
            out[row, links[i, 1]] += bodies[i, _SCALE] * (
                bodies[i, _AXIS] * n0 + bodies[i, _AXIS + 1] * n1 + bodies[i, _AXIS + 2] * n2
            )
        p = links[i, 0]
        if p >= 0:
            pf0 = body[i, 0] * f0 + body[i, 1] * f1 + body[i, 2] * f2
            pf1 = body[i, 3] * f0 + body[i, 4] * f1 + body[i, 5] * f2
            pf2 = body[i, 6] * f0 + body[i, 7] * f1 + body[i, 8] * f2
            c0, c1, c2 = _cross(
                body[i, _ORIGIN], body[i, _ORIGIN + 1], body[i, _ORIGIN + 2], pf0, pf1, pf2
            )
            body[p, col] += pf0
            body[p, col + 1] += pf1
            body[p, col + 2] += pf2
            body[p, col + 3] += body[i, 0] * n0 + body[i, 1] * n1 + body[i, 2] * n2 + c0
            body[p, col + 4] += body[i, 3] * n0 + body[i, 4] * n1 + body[i, 5] * n2 + c1
            body[p, col + 5] += body[i, 6] * n0 + body[i, 7] * n1 + body[i, 8] * n2 + c2


@nb.njit(**HOT)
def _mass_q(tree: Tree, vec: np.ndarray, body: np.ndarray, column: np.ndarray) -> None:
    """Joint-space inertia M_q in vec[_MQ:] by the composite-rigid-body algorithm (Pinocchio's
    ``crba``): each subtree's mass, first moment and inertia about its joint origin are summed
    from the leaves inwards; M_q[a, b] collects Sᵀ I_c S along the chain (mimic joints add their
    scaling on both sides; kg m² between revolute joints, kg m between a revolute and a prismatic
    one, kg between prismatic ones). ``column[i]`` holds the composite of body i: mass, first
    moment (3), inertia about the origin (9, row-major), in body i's frame.
    """
    bodies, links = tree.bodies, tree.links
    nb_, nv = links.shape[0], vec.shape[1]
    for a in range(nv):
        for b in range(nv):
            vec[_MQ + a, b] = 0.0
    for i in range(nb_):  # each body alone: I_origin = I_com + m (|c|² E − c cᵀ)
        m = bodies[i, _MASS]
        cx, cy, cz = bodies[i, _COM], bodies[i, _COM + 1], bodies[i, _COM + 2]
        cc = cx * cx + cy * cy + cz * cz
        column[i, 0], column[i, 1], column[i, 2], column[i, 3] = m, m * cx, m * cy, m * cz
        com = (cx, cy, cz)
        for r in range(3):  # symmetric: the upper triangle, mirrored
            for c in range(r, 3):
                shift = m * ((cc if r == c else 0.0) - com[r] * com[c])
                column[i, 4 + 3 * r + c] = bodies[i, _INERTIA + 3 * r + c] + shift
                column[i, 4 + 3 * c + r] = column[i, 4 + 3 * r + c]
    for i in range(nb_ - 1, -1, -1):
        ux, uy, uz = bodies[i, _AXIS], bodies[i, _AXIS + 1], bodies[i, _AXIS + 2]
        gi, ki = bodies[i, _SCALE], links[i, 1]
        if bodies[i, _KIND] == _PRISMATIC:
            # the subtree's momentum for a unit rate of joint i: linear m s, angular h × s
            m = column[i, 0]
            f0, f1, f2 = m * ux, m * uy, m * uz
            n0, n1, n2 = _cross(column[i, 1], column[i, 2], column[i, 3], ux, uy, uz)
            vec[_MQ + ki, ki] += gi * gi * (ux * f0 + uy * f1 + uz * f2)
        else:
            # the subtree's momentum for a unit rate of joint i: linear s × h, angular I s
            f0, f1, f2 = _cross(ux, uy, uz, column[i, 1], column[i, 2], column[i, 3])
            n0 = column[i, 4] * ux + column[i, 5] * uy + column[i, 6] * uz
            n1 = column[i, 7] * ux + column[i, 8] * uy + column[i, 9] * uz
            n2 = column[i, 10] * ux + column[i, 11] * uy + column[i, 12] * uz
            vec[_MQ + ki, ki] += gi * gi * (ux * n0 + uy * n1 + uz * n2)
        j = i
        while links[j, 0] >= 0:  # carry it up the chain of ancestors
            t0, t1, t2 = body[j, _ORIGIN], body[j, _ORIGIN + 1], body[j, _ORIGIN + 2]
            pf0 = body[j, 0] * f0 + body[j, 1] * f1 + body[j, 2] * f2
            pf1 = body[j, 3] * f0 + body[j, 4] * f1 + body[j, 5] * f2
            pf2 = body[j, 6] * f0 + body[j, 7] * f1 + body[j, 8] * f2
            c0, c1, c2 = _cross(t0, t1, t2, pf0, pf1, pf2)
            pn0 = body[j, 0] * n0 + body[j, 1] * n1 + body[j, 2] * n2 + c0
            pn1 = body[j, 3] * n0 + body[j, 4] * n1 + body[j, 5] * n2 + c1
            pn2 = body[j, 6] * n0 + body[j, 7] * n1 + body[j, 8] * n2 + c2
            f0, f1, f2, n0, n1, n2 = pf0, pf1, pf2, pn0, pn1, pn2
            j = links[j, 0]
            kj = links[j, 1]
            if bodies[j, _KIND] == _PRISMATIC:
                entry = gi * bodies[j, _SCALE] * (bodies[j, _AXIS] * f0 + bodies[j, _AXIS + 1] * f1
                                                  + bodies[j, _AXIS + 2] * f2)  # fmt: skip
            else:
                entry = gi * bodies[j, _SCALE] * (bodies[j, _AXIS] * n0 + bodies[j, _AXIS + 1] * n1
                                                  + bodies[j, _AXIS + 2] * n2)  # fmt: skip
            vec[_MQ + ki, kj] += entry
            vec[_MQ + kj, ki] += entry
        p = links[i, 0]
        if p >= 0:  # add the subtree to its parent's, in the parent's frame
            m = column[i, 0]
            t0, t1, t2 = body[i, _ORIGIN], body[i, _ORIGIN + 1], body[i, _ORIGIN + 2]
            h0 = body[i, 0] * column[i, 1] + body[i, 1] * column[i, 2] + body[i, 2] * column[i, 3]
            h1 = body[i, 3] * column[i, 1] + body[i, 4] * column[i, 2] + body[i, 5] * column[i, 3]
            h2 = body[i, 6] * column[i, 1] + body[i, 7] * column[i, 2] + body[i, 8] * column[i, 3]
            column[p, 0] += m
            column[p, 1] += h0 + m * t0
            column[p, 2] += h1 + m * t1
            column[p, 3] += h2 + m * t2
            t, h = (t0, t1, t2), (h0, h1, h2)
            tt, th = t0 * t0 + t1 * t1 + t2 * t2, t0 * h0 + t1 * h1 + t2 * h2
            for c in range(3):  # R I Rᵀ as R (I Rᵀ), column c of I Rᵀ first; symmetric: r ≤ c
                rc0, rc1, rc2 = body[i, 3 * c], body[i, 3 * c + 1], body[i, 3 * c + 2]
                x0 = column[i, 4] * rc0 + column[i, 5] * rc1 + column[i, 6] * rc2
                x1 = column[i, 7] * rc0 + column[i, 8] * rc1 + column[i, 9] * rc2
                x2 = column[i, 10] * rc0 + column[i, 11] * rc1 + column[i, 12] * rc2
                for r in range(c + 1):
                    rotated = body[i, 3 * r] * x0 + body[i, 3 * r + 1] * x1 + body[i, 3 * r + 2] * x2
                    diag = (m * tt + 2.0 * th) if r == c else 0.0
                    entry = rotated + (diag - m * t[r] * t[c] - t[r] * h[c] - h[r] * t[c])
                    column[p, 4 + 3 * r + c] += entry
                    if r != c:
                        column[p, 4 + 3 * c + r] += entry


class Work(NamedTuple):
    """Scratch arrays of :func:`mass_and_bias` (one per caller)."""

    body: np.ndarray  # (nb, 24): rotation, velocities, accelerations / forces, origin
    column: np.ndarray  # (nb, 21): the same for one column of M
    vectors: np.ndarray  # (4 + nv, nv): rows _Q, _V, _NLE, _COLUMN, then M_q from _MQ


_Q, _V, _NLE, _COLUMN, _MQ = 0, 1, 2, 3, 4  # rows of Work.vectors


@nb.njit(cache=True)
def workspace(tree: Tree) -> Work:
    """Scratch space for :func:`mass_and_bias`."""
    nb_, n = tree.links.shape[0], tree.motor.shape[0]
    return Work(np.zeros((nb_, _WORK_COLUMNS)), np.zeros((nb_, 21)), np.zeros((4 + n, n)))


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

    Those units are a revolute robot's; a motor driving a prismatic joint (θ in m) has its force
    in N and its rows and columns of M in kg m (with a revolute motor) or kg (with a prismatic
    one), its rotor inertia in kg. The same quantities as :meth:`RobotModel.dynamics` (``gravity=True``) or
    :meth:`RobotModel.mass_matrix` and :meth:`RobotModel.bias` (``gravity=False``):
    M = Tᵀ M_q(Tθ) T + diag(J_rotor), h = Tᵀ nle(Tθ, Tθ̇). ``work`` comes from :func:`workspace`.
    """
    zero = np.int64(0)
    _mass_and_bias_at(tree, theta, zero, dtheta, zero, gravity, m_out, h_out, work.body, work.column,
                      work.vectors)  # fmt: skip


@nb.njit(**HOT)
def _mass_and_bias_at(
    tree: Tree, x: np.ndarray, i_theta: int, xd: np.ndarray, i_dtheta: int, gravity: bool,
    m_out: np.ndarray, h_out: np.ndarray, body: np.ndarray, column: np.ndarray, vec: np.ndarray,
) -> None:  # fmt: skip
    """:func:`mass_and_bias` at θ = x[i_theta : i_theta + n], θ̇ = xd[i_dtheta : …] (no views:
    array views cost reference counting in a hot kernel).

    Callers pass constants as ``np.int64(0)`` and ``np.bool_(True)``: a bare 0 or True is a numba literal
    type, and each combination of them would compile this tree walk once more (4 s each).
    """
    n = m_out.shape[0]
    tmap = tree.motor
    for r in range(n):
        acc_q = 0.0
        acc_v = 0.0
        for c in range(n):
            acc_q += tmap[r, c] * x[i_theta + c]
            acc_v += tmap[r, c] * xd[i_dtheta + c]
        vec[_Q, r] = acc_q
        vec[_V, r] = acc_v
    _kinematics(tree, vec, body)
    _rnea(tree, vec, gravity, body)
    _mass_q(tree, vec, body, column)
    for r in range(n):
        acc = 0.0
        for c in range(n):
            acc += tmap[c, r] * vec[_NLE, c]
        h_out[r] = acc
        for j in range(n):
            acc = 0.0
            for a in range(n):
                for b in range(n):
                    acc += tmap[a, r] * vec[_MQ + a, b] * tmap[b, j]
            m_out[r, j] = acc + (tmap[r, n] if r == j else 0.0)


@nb.njit(cache=True)
def frame_origins(tree: Tree, theta: np.ndarray, body: int, placement: np.ndarray, out: np.ndarray) -> None:
    """out[k] = the origin (m, base frame) of a frame fixed to body ``body`` (-1: the base) at
    ``placement[0:3]`` (m, in that body's frame), at motor positions ``theta[k]`` (rad or m).

    Forward kinematics on the tree: q = T θ, each body's rotation and origin in its parent's
    frame (as the dynamics take them), composed from the frame's body down to the base.
    """
    n = tree.motor.shape[0]
    links, tmap = tree.links, tree.motor
    frames = np.zeros((links.shape[0], _WORK_COLUMNS))
    vec = np.zeros((1, n))
    for k in range(theta.shape[0]):
        for r in range(n):
            acc = 0.0
            for c in range(n):
                acc += tmap[r, c] * theta[k, c]
            vec[_Q, r] = acc
        _kinematics(tree, vec, frames)
        x0, x1, x2 = placement[0], placement[1], placement[2]
        i = body
        while i >= 0:
            x0, x1, x2 = (
                frames[i, 0] * x0 + frames[i, 1] * x1 + frames[i, 2] * x2 + frames[i, _ORIGIN],
                frames[i, 3] * x0 + frames[i, 4] * x1 + frames[i, 5] * x2 + frames[i, _ORIGIN + 1],
                frames[i, 6] * x0 + frames[i, 7] * x1 + frames[i, 8] * x2 + frames[i, _ORIGIN + 2],
            )
            i = links[i, 0]
        out[k, 0], out[k, 1], out[k, 2] = x0, x1, x2


# Plant parameters, one float array (few arrays per call: see the module docstring).
# Scalars first, then rows of one value per motor starting at PLANT_MOTOR.
P_FLEXIBLE, P_N_MECH, P_FRICTION, P_SMOOTHING, P_RIPPLE = range(5)
P_LOAD, P_LOAD_START, P_LOAD_W, P_LAG, P_PROXIMAL = range(5, 10)
PLANT_MOTOR = 10
M_STIFFNESS, M_DAMPING, M_ROTOR, M_COULOMB, M_VISCOUS, M_RIPPLE, M_LOAD_STEP, M_LOAD_SINE, M_LIMIT = range(9)
M_WAVENUMBER = 9
PLANT_ROWS = 10
# Servo gains, one float array of rows per motor; servo integers.
S_KP, S_KD, S_LIMIT = range(3)
I_NX, I_SELECT, I_NOTCH, I_DOB = range(4)


class PlantKernel(NamedTuple):
    """A :class:`~ddrobot.plant.Plant` as kernel data (absent terms have zero coefficients).

    ``params`` holds, at the ``P_*`` indices, flexible (1/0), the number of mechanical states,
    friction (1/0), the tanh smoothing (rad/s), ripple (1/0), load (1/0),
    its start (s) and sine frequency (rad/s), the current-loop lag (s, 0 = none), proximal bodies on
    the encoder side (1/0: ``rotor_tree`` is the encoder side's dynamics); then from
    ``PLANT_MOTOR`` one row of n values per ``M_*`` index: spring stiffness (N m/rad), damping
    (N m s/rad), rotor inertia (kg m²), Coulomb (N m) and viscous (N m s/rad) friction, ripple
    amplitude (N m), load step and sine amplitude (N m), torque limit (N m, inf = none), ripple
    wavenumber (rad of ripple phase per rad or m of rotor position). On a prismatic axis every
    N m reads N and every rad reads m.
    """

    tree: Tree  # link side (flexible) or the whole arm with rotors (rigid)
    params: np.ndarray
    rotor_tree: Tree  # encoder side with proximal bodies (used when params[P_PROXIMAL] = 1)


class ServoKernel(NamedTuple):
    """A :class:`~controllers.ServoController` as kernel data: its blocks' discrete coefficients.

    ``gains`` rows (``S_*``): kp (1/s²), kd (1/s), torque limit (N m, inf = none); ``ints``
    (``I_*``): estimator states nx, fed-back output column, notch (1/0), DOB (1/0).
    """

    tree: Tree  # the controller's model
    estimator: np.ndarray  # (m, nx + ny, nx + 2): [Ad Bd; Cd Dd] of the combined estimators
    estimator_nonzero: np.ndarray  # int64 (m, nx + ny, nx + 3): per row, count then column indices
    dob: np.ndarray  # (m, 2, 3): [Ad Bd; Cd Dd] of the disturbance observer (zeros without)
    dob_nonzero: np.ndarray  # int64 (m, 2, 4)
    gains: np.ndarray  # (3, n)
    ints: np.ndarray  # int64 (4,)


@nb.njit(**HOT)
def _motor(params: np.ndarray, row: int, n: int, i: int) -> float:
    return params[PLANT_MOTOR + row * n + i]


@nb.njit(**HOT)
def _solve(m: np.ndarray, b: np.ndarray, out: np.ndarray, lu: np.ndarray) -> None:
    """out = M⁻¹ b for a symmetric positive-definite M (closed form for 2×2, as Plant.rhs);
    ``lu`` (n, n) is scratch for the Cholesky factor."""
    n = len(b)
    if n == 2:
        a, bb, c, d = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
        det = a * d - bb * c
        b0, b1 = b[0], b[1]
        out[0] = (d * b0 - bb * b1) / det
        out[1] = (a * b1 - c * b0) / det
        return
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


class Scratch(NamedTuple):
    """Scratch arrays of the loop's kernels (allocated once per :func:`run_ticks` call)."""

    mass: np.ndarray  # (n, n)
    lu: np.ndarray  # (n, n)
    force: np.ndarray  # (n,)
    acc: np.ndarray  # (n,)
    nle: np.ndarray  # (n,)
    rotor_force: np.ndarray  # (n,)
    dob_out: np.ndarray  # (n, 2)
    body: np.ndarray  # Work.body
    column: np.ndarray  # Work.column
    vectors: np.ndarray  # Work.vectors


@nb.njit(cache=True)
def _scratch(tree: Tree) -> Scratch:
    n = tree.motor.shape[0]
    w = workspace(tree)
    return Scratch(np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                   np.zeros((n, 2)), w.body, w.column, w.vectors)  # fmt: skip


@nb.njit(**HOT)
def plant_rhs(
    pk: PlantKernel, t: float, y: np.ndarray, command: np.ndarray, dy: np.ndarray, sc: Scratch
) -> None:
    """dy/dt of the plant (as Plant.rhs) with the clipped torque command (N m) held."""
    tree, params = pk.tree, pk.params
    n = len(command)
    flexible = params[P_FLEXIBLE] > 0
    proximal = params[P_PROXIMAL] > 0
    n_mech = int(params[P_N_MECH])
    lag = params[P_LAG]
    vel0 = 2 * n if flexible else n  # rotor velocity
    force = sc.force
    for i in range(n):
        tau = y[n_mech + i] if lag > 0 else command[i]
        if params[P_RIPPLE] > 0:
            tau = tau + _motor(params, M_RIPPLE, n, i) * math.sin(_motor(params, M_WAVENUMBER, n, i) * y[i])
        if params[P_FRICTION] > 0:
            wr = y[vel0 + i]
            tau = tau - (
                _motor(params, M_COULOMB, n, i) * math.tanh(wr / params[P_SMOOTHING])
                + _motor(params, M_VISCOUS, n, i) * wr
            )
        load = 0.0
        start = params[P_LOAD_START]
        if params[P_LOAD] > 0 and t >= start:
            load = _motor(params, M_LOAD_STEP, n, i) + _motor(params, M_LOAD_SINE, n, i) * math.sin(
                params[P_LOAD_W] * (t - start)
            )
        if flexible:
            k, c = _motor(params, M_STIFFNESS, n, i), _motor(params, M_DAMPING, n, i)
            spring = k * y[i] - k * y[n + i] + c * y[2 * n + i] - c * y[3 * n + i]
            if proximal:
                sc.rotor_force[i] = tau - spring
            else:
                dy[2 * n + i] = (tau - spring) / _motor(params, M_ROTOR, n, i)
            force[i] = spring + load
        else:
            force[i] = tau + load
    zero, gravity = np.int64(0), np.bool_(True)  # not numba literals (see _mass_and_bias_at)
    if proximal:  # the encoder side's own dynamics: M_r(θ_r) θ̈_r + h_r = τ − spring
        rf = sc.rotor_force
        _mass_and_bias_at(pk.rotor_tree, y, zero, y, 2 * n, gravity, sc.mass, sc.nle, sc.body, sc.column,
                          sc.vectors)  # fmt: skip
        for i in range(n):
            rf[i] -= sc.nle[i]
        _solve(sc.mass, rf, sc.acc, sc.lu)
        for i in range(n):
            dy[2 * n + i] = sc.acc[i]
    if flexible:
        _mass_and_bias_at(tree, y, n, y, 3 * n, gravity, sc.mass, sc.nle, sc.body, sc.column, sc.vectors)
    else:
        _mass_and_bias_at(tree, y, zero, y, n, gravity, sc.mass, sc.nle, sc.body, sc.column, sc.vectors)
    for i in range(n):
        force[i] -= sc.nle[i]
    _solve(sc.mass, force, sc.acc, sc.lu)
    for i in range(n):
        if flexible:
            dy[i] = y[2 * n + i]
            dy[n + i] = y[3 * n + i]
            dy[3 * n + i] = sc.acc[i]
        else:
            dy[i] = y[n + i]
            dy[n + i] = sc.acc[i]
        if lag > 0:
            dy[n_mech + i] = (command[i] - y[n_mech + i]) / lag


@nb.njit(**HOT)
def rk4_step(
    pk: PlantKernel, t: float, y: np.ndarray, command: np.ndarray, dt: float, substeps: int,
    stages: np.ndarray, sc: Scratch,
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
            plant_rhs(pk, ts, y, command, k1, sc)
        for j in range(ns):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        plant_rhs(pk, ts + 0.5 * h, tmp, command, k2, sc)
        for j in range(ns):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        plant_rhs(pk, ts + 0.5 * h, tmp, command, k3, sc)
        for j in range(ns):
            tmp[j] = y[j] + h * k3[j]
        plant_rhs(pk, ts + h, tmp, command, k4, sc)
        for j in range(ns):
            y[j] = y[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


def nonzero_columns(system: np.ndarray) -> np.ndarray:
    """Per channel and row of ``system`` (m, rows, cols): the count of non-zero entries, then
    their column indices in ascending order (int64, (m, rows, cols + 1))."""
    m, rows, cols = system.shape
    table = np.zeros((m, rows, cols + 1), dtype=np.int64)
    for c in range(m):
        for r in range(rows):
            idx = np.flatnonzero(system[c, r])
            table[c, r, 0] = len(idx)
            table[c, r, 1 : 1 + len(idx)] = idx
    return table


@nb.njit(**HOT)
def _lti_step(system: np.ndarray, nonzero: np.ndarray, buf: np.ndarray, nx: int, out: np.ndarray) -> None:
    """One step of per-channel [Ad Bd; Cd Dd] on buf = [x, u] (x updated; outputs in out), summed
    in the order of :meth:`controllers.DiscreteSystem.step`, so both give the same bits. The
    exact zeros of the block-sparse interconnection are skipped (adding 0·x changes no bit)."""
    rows = system.shape[1]
    shared = system.shape[0] == 1
    for c in range(buf.shape[0]):
        ch = 0 if shared else c
        for r in range(rows):
            acc = 0.0
            for q in range(1, nonzero[ch, r, 0] + 1):
                k = nonzero[ch, r, q]
                acc += system[ch, r, k] * buf[c, k]
            out[c, r] = acc
        for r in range(nx):
            buf[c, r] = out[c, r]


@nb.njit(**HOT)
def servo_step(
    sk: ServoKernel, est: np.ndarray, dob: np.ndarray, theta: np.ndarray, ref: np.ndarray, k: int,
    out: np.ndarray, signals: np.ndarray, saturated: np.ndarray, sc: Scratch,
) -> None:  # fmt: skip
    """One ServoController.step at tick k.

    ``est``/``dob``: the [x, u] buffers of the combined estimator and the DOB; ``ref`` (3, N, n):
    reference angle, velocity, acceleration; ``out`` (n, nx + ny): the estimator's step;
    ``signals`` rows: 0 v (in: previous tick's, out: this tick's), 1 τ, 2 d̂, 3 feedback
    velocity, 4 scratch.
    """
    n = len(theta)
    nx = sk.ints[I_NX]
    gains = sk.gains
    for i in range(n):
        est[i, nx] = theta[i]
        est[i, nx + 1] = signals[0, i]
    _lti_step(sk.estimator, sk.estimator_nonzero, est, nx, out)
    v = sc.acc
    for i in range(n):
        vel = out[i, nx + sk.ints[I_SELECT]]
        signals[3, i] = vel
        error, rate_error = ref[0, k, i] - theta[i], ref[1, k, i] - vel
        v[i] = ref[2, k, i] + gains[S_KP, i] * error + gains[S_KD, i] * rate_error
    if sk.ints[I_DOB] > 0:
        for i in range(n):
            dob[i, 1] = signals[3, i]
            dob[i, 2] = signals[0, i]
        _lti_step(sk.dob, sk.dob_nonzero, dob, 1, sc.dob_out)
        for i in range(n):
            signals[2, i] = sc.dob_out[i, 1]
            v[i] = v[i] - signals[2, i]
    else:
        for i in range(n):
            signals[2, i] = 0.0
    zero, gravity = np.int64(0), np.bool_(True)  # M̂ and ĥ + ĝ: the model compensates gravity
    _mass_and_bias_at(sk.tree, theta, zero, signals[3], zero, gravity, sc.mass, sc.nle, sc.body, sc.column,
                      sc.vectors)  # fmt: skip
    any_saturated = False
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += sc.mass[i, j] * v[j]
        tau = acc + sc.nle[i]
        saturated[i] = abs(tau) > gains[S_LIMIT, i]
        any_saturated = any_saturated or saturated[i]
        signals[1, i] = tau
    if any_saturated:
        for i in range(n):
            limit = gains[S_LIMIT, i]
            signals[1, i] = min(max(signals[1, i], -limit), limit)
            sc.force[i] = signals[1, i] - sc.nle[i]
        _solve(sc.mass, sc.force, v, sc.lu)
    for i in range(n):
        signals[0, i] = v[i]


@nb.njit(cache=True)
def run_ticks(
    k0: int, k1: int, dt: float, substeps: int, delay: int, aligned: int, pk: PlantKernel, sk: ServoKernel,
    encoder: np.ndarray, noise: np.ndarray, ref: np.ndarray, y: np.ndarray, est: np.ndarray,
    dob: np.ndarray, signals: np.ndarray, pending: np.ndarray, rules: np.ndarray, log: np.ndarray,
    saturated_log: np.ndarray,
) -> tuple[int, int, float]:  # fmt: skip
    """Run ticks k0 … k1 − 1 (or until a stop rule); returns (ticks done, status, event time s).

    ``encoder``: noise (counts), then one count per motor (rad, or m on a linear axis; 0 = ideal);
    ``noise`` (N, n) standard-normal draws; ``ref`` (3, N, n) reference angle, velocity,
    acceleration; ``signals`` (5, n) the servo signals; ``pending`` (2, delay + 1, n) the
    computation delay rings of the torque commands and of their v; the estimators get the v of
    tick k − 1 − ``aligned`` (``aligned`` = ``delay``: of the torque that acted over the last
    period; 0: of the last command, a delay the servo ignores);
    ``rules``: max rotor velocity (rad/s), max twist (rad), stop on saturation (1/0).
    Status: CONTINUE, FINISHED (the last tick of ``ref`` logged), SATURATED (stopped at the first
    clipped torque), DIVERGED (non-finite state, rotor too fast or twist too large).
    """
    n = signals.shape[1]
    n_ticks = ref.shape[1]
    ns = len(y)
    tree, params = pk.tree, pk.params
    nx, select, notch = sk.ints[I_NX], sk.ints[I_SELECT], sk.ints[I_NOTCH] > 0
    sc = _scratch(tree if tree.links.shape[0] >= sk.tree.links.shape[0] else sk.tree)
    stages = np.zeros((5, ns))
    dy = stages[0]
    theta = np.zeros(n)
    tau = np.zeros(n)
    sat = np.zeros(n, dtype=np.bool_)
    out = np.zeros((n, sk.estimator.shape[1]))
    flexible = params[P_FLEXIBLE] > 0
    n_mech, lag = int(params[P_N_MECH]), params[P_LAG]
    vel0 = 2 * n if flexible else n
    link0 = n if flexible else 0
    noise_counts = encoder[0]
    for k in range(k0, k1):
        t = k * dt
        for i in range(n):  # the encoder (Encoder.quantize)
            resolution = encoder[1 + i]
            if resolution > 0:
                counts = y[i] / resolution
                if noise_counts > 0:
                    counts = counts + noise_counts * noise[k, i]
                theta[i] = np.rint(counts) * resolution
            else:
                theta[i] = y[i]
        slot = k % (delay + 1)  # the computation delay: rings of delay + 1 commands and their v
        seen = (k + delay - aligned) % (delay + 1)  # v of tick k − 1 − aligned
        for i in range(n):  # aligned = delay: the estimators see v of the torque applied last period
            signals[0, i] = pending[1, seen, i] if k > aligned else 0.0
        servo_step(sk, est, dob, theta, ref, k, out, signals, sat, sc)
        for i in range(n):
            pending[0, slot, i] = signals[1, i]
            pending[1, slot, i] = signals[0, i]
        out_slot = (k + 1) % (delay + 1)
        for i in range(n):
            limit = _motor(params, M_LIMIT, n, i)
            tau[i] = min(max(pending[0, out_slot, i], -limit), limit) if k >= delay else 0.0
        plant_rhs(pk, t, y, tau, dy, sc)
        for i in range(n):
            log[0, k, i] = y[i]
            log[1, k, i] = y[vel0 + i]
            log[2, k, i] = y[link0 + i]
            log[3, k, i] = y[vel0 + n + i] if flexible else y[n + i]
            log[4, k, i] = theta[i]
            for j in range(4):
                log[5 + j, k, i] = out[i, nx + j]
            log[9, k, i] = out[i, nx + 4] if notch else np.nan
            log[10, k, i] = out[i, nx + select]
            log[11, k, i] = signals[0, i]
            log[12, k, i] = signals[2, i]
            log[13, k, i] = signals[1, i]
            log[14, k, i] = y[n_mech + i] if lag > 0 else tau[i]
            log[15, k, i] = dy[3 * n + i] if flexible else dy[n + i]
            saturated_log[k, i] = sat[i]
        if k == n_ticks - 1:
            return k + 1 - k0, FINISHED, t
        if rules[2] > 0:
            for i in range(n):
                if sat[i]:
                    return k + 1 - k0, SATURATED, t
        rk4_step(pk, t, y, tau, dt, substeps, stages, sc)
        bad = False
        for j in range(ns):
            bad = bad or not np.isfinite(y[j])
        for i in range(n):
            bad = bad or abs(y[vel0 + i]) > rules[0] or abs(y[i] - y[link0 + i]) > rules[1]
        if bad:
            return k + 1 - k0, DIVERGED, t + dt
    return k1 - k0, CONTINUE, (k1 - 1) * dt


@nb.njit(cache=True)
def servo_replay(
    sk: ServoKernel, est: np.ndarray, dob: np.ndarray, v0: np.ndarray, theta: np.ndarray, ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`servo_step` over a logged encoder signal theta (N, n) and references (3, N, n).

    Returns the estimator outputs (N, n, ny), the signals (N, 4, n: v, τ, d̂, feedback velocity)
    and the saturation flags (N, n). ``est``/``dob`` are advanced in place.
    """
    n_ticks, n = theta.shape
    nx = sk.ints[I_NX]
    sc = _scratch(sk.tree)
    out = np.zeros((n, sk.estimator.shape[1]))
    signals = np.zeros((5, n))
    signals[0] = v0
    estimates = np.zeros((n_ticks, n, sk.estimator.shape[1] - nx))
    logged = np.zeros((n_ticks, 4, n))
    saturated = np.zeros((n_ticks, n), dtype=np.bool_)
    sat = np.zeros(n, dtype=np.bool_)
    for k in range(n_ticks):
        servo_step(sk, est, dob, theta[k], ref, k, out, signals, sat, sc)
        estimates[k] = out[:, nx:]
        logged[k] = signals[:4]
        saturated[k] = sat
    return estimates, logged, saturated
