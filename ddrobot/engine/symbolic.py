"""The robot's symbolic model (CasADi SX): the plant's right-hand side and one servo tick.

One algorithm, several scalar types (Pinocchio's shape): the rigid-body dynamics are the
numba kernels' own RNEA and CRBA (:mod:`ddrobot.kernels`, ``_mass_and_bias_at``) run once in
plain Python on CasADi symbols instead of doubles. CasADi folds every operation on constants
(the joint placements, axes and the motor map T, so T = identity vanishes), keeps the rest as
an expression graph, differentiates it (:func:`plant_jacobians`) and hands it to
:mod:`ddrobot.engine.ccode`, which prints it as straight-line C.

What a sweep or a tuning varies is a runtime input, never a constant of the build: each body's
inertial parameters (mass, centre of mass, rotational inertia about it: 10 per body), the rotor
inertias, springs, damping, friction, ripple, load, current-loop lag, gains and the estimators'
discrete coefficients. What is structural (part of the build's key,
:mod:`ddrobot.engine.parameters`): the tree's joints and placements, T, gravity, which plant terms are
present, the estimators' state count and the zero pattern of their coefficients.

Units: s, rad, rad/s, N m, kg m² (m, m/s, N, kg on a prismatic axis).
"""

from __future__ import annotations

import inspect
import math
import sys
import types
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ddrobot import kernels as k
from ddrobot.engine.parameters import (
    BODY_PARAMETERS,
    nonzeros,
    plant_structure,
)
from ddrobot.kernels import PlantKernel, ServoKernel, Tree

__all__ = ["PlantModel", "ServoModel", "model_function", "plant_jacobians", "plant_model", "servo_model"]

_INERTIA_INDEX = (0, 1, 2, 1, 3, 4, 2, 4, 5)  # row-major 3×3 from the 6 unique entries


class _Scalars(types.SimpleNamespace):
    """``np`` and ``math`` of the kernels' source run on symbols: the functions it calls on a
    scalar act on CasADi's SX where given one, on floats otherwise."""

    def __init__(self, fallback: Any) -> None:
        super().__init__()
        self._fallback = fallback

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fallback, name)

    @staticmethod
    def cos(x: Any) -> Any:
        return ca.cos(x) if isinstance(x, ca.SX) else math.cos(x)

    @staticmethod
    def sin(x: Any) -> Any:
        return ca.sin(x) if isinstance(x, ca.SX) else math.sin(x)

    @staticmethod
    def sqrt(x: Any) -> Any:
        return ca.sqrt(x) if isinstance(x, ca.SX) else math.sqrt(x)


_KERNELS: dict[str, Any] = {}


def _kernels() -> dict[str, Any]:
    """The namespace of :mod:`ddrobot.kernels`' source run without numba (its functions plain
    Python, so they take symbols); built once per process."""
    if _KERNELS:
        return _KERNELS
    fake = types.ModuleType("numba")
    fake.njit = lambda *a, **kw: a[0] if a and callable(a[0]) else (lambda f: f)  # type: ignore[attr-defined]
    code = compile(inspect.getsource(k), k.__file__ or "kernels.py", "exec")
    namespace: dict[str, Any] = {"__name__": "ddrobot._kernels_symbolic"}
    saved = sys.modules.get("numba")
    sys.modules["numba"] = fake
    try:
        exec(code, namespace)  # noqa: S102 - the package's own module source
    finally:
        if saved is not None:
            sys.modules["numba"] = saved
        else:
            del sys.modules["numba"]
    namespace["np"], namespace["math"] = _Scalars(np), _Scalars(math)
    _KERNELS.update(namespace)
    return _KERNELS


# ----------------------------------------------------------------------------------------------
# trees on symbols


def _symbolic_tree(tree: Tree, pi: ca.SX) -> Any:
    """``tree`` with its inertial columns and rotor inertias replaced by the symbols ``pi``
    (laid out as :func:`inertial_parameters`), as the kernels' ``Tree``."""
    ns = _kernels()
    nb_, n = tree.links.shape[0], tree.motor.shape[0]
    bodies = tree.bodies.astype(object)
    for i in range(nb_):
        base = BODY_PARAMETERS * i
        bodies[i, k._MASS] = pi[base]
        for a in range(3):
            bodies[i, k._COM + a] = pi[base + 1 + a]
        for a, j in enumerate(_INERTIA_INDEX):
            bodies[i, k._INERTIA + a] = pi[base + 4 + j]
    motor = tree.motor.astype(object)
    for r in range(n):
        motor[r, n] = pi[BODY_PARAMETERS * nb_ + r]
    return ns["Tree"](tree.links, bodies, motor, tree.gravity.astype(object))


def _mass_and_nle(tree: Any, theta: list, dtheta: list) -> tuple[np.ndarray, list]:
    """M(θ) (n, n) and h(θ, θ̇) + g(θ) (n) of a symbolic tree, by the kernels' RNEA and CRBA."""
    ns = _kernels()
    n, nb_ = tree.motor.shape[0], tree.links.shape[0]
    m_out = np.full((n, n), 0.0, dtype=object)
    h_out = np.full(n, 0.0, dtype=object)
    body = np.full((nb_, ns["_WORK_COLUMNS"]), 0.0, dtype=object)
    column = np.full((nb_, 21), 0.0, dtype=object)
    vec = np.full((4 + n, n), 0.0, dtype=object)
    x, xd = np.array(theta, dtype=object), np.array(dtheta, dtype=object)
    ns["_mass_and_bias_at"](tree, x, 0, xd, 0, True, m_out, h_out, body, column, vec)
    return m_out, list(h_out)


def model_function(tree: Tree, theta: ca.SX, dtheta: ca.SX, pi: ca.SX) -> tuple[ca.SX, ca.SX]:
    """M(θ) (n × n) and h(θ, θ̇) + g(θ) (n) of ``tree`` on the inertial parameters ``pi`` (laid out
    as :func:`~ddrobot.engine.parameters.inertial_parameters`), as CasADi expressions."""
    n = tree.motor.shape[0]
    q, qd = [theta[i] for i in range(n)], [dtheta[i] for i in range(n)]
    m, h = _mass_and_nle(_symbolic_tree(tree, pi), q, qd)
    return ca.vertcat(*[ca.horzcat(*m[i]) for i in range(n)]), ca.vertcat(*h)


def _solve(m: np.ndarray, b: list) -> list:
    """M⁻¹ b by the kernels' ``_solve`` (closed form for 2×2, Cholesky otherwise), on symbols."""
    n = len(b)
    out = np.full(n, 0.0, dtype=object)
    lu = np.full((n, n), 0.0, dtype=object)
    _kernels()["_solve"](m, np.array(b, dtype=object), out, lu)
    return list(out)


# ----------------------------------------------------------------------------------------------
# the plant


@dataclass(frozen=True)
class PlantModel:
    """The plant's right-hand side dy/dt = f(t, y, u, p) as a CasADi function.

    ``p`` is :func:`plant_parameters` of a :class:`~ddrobot.kernels.PlantKernel` (its ``params``
    vector, then the link side's and the encoder side's inertial parameters); plants of one
    :func:`~ddrobot.engine.parameters.plant_structure` share one build.
    """

    function: ca.Function
    n: int
    n_states: int


def plant_model(pk: PlantKernel, n_states: int) -> PlantModel:
    """The symbolic right-hand side of ``pk`` (as :func:`ddrobot.kernels.plant_rhs`, in the same
    order of operations) with ``n_states`` states."""
    n, _, (flexible, friction, ripple, load, lag, proximal), _, _ = plant_structure(pk, n_states)
    n_link = BODY_PARAMETERS * pk.tree.links.shape[0] + n
    n_rotor = BODY_PARAMETERS * pk.rotor_tree.links.shape[0] + n if proximal else 0
    n_p = len(pk.params) + n_link + n_rotor
    t, y, u, p = ca.SX.sym("t"), ca.SX.sym("y", n_states), ca.SX.sym("u", n), ca.SX.sym("p", n_p)
    pi_link = p[len(pk.params) : len(pk.params) + n_link]

    def motor(row: int, i: int) -> ca.SX:
        return p[k.PLANT_MOTOR + row * n + i]

    n_mech = 4 * n if flexible else 2 * n
    vel0 = 2 * n if flexible else n
    dy: list[Any] = [None] * n_states
    force: list[Any] = [None] * n
    rotor_force: list[Any] = [None] * n
    for i in range(n):
        tau = y[n_mech + i] if lag else u[i]
        if ripple:
            tau = tau + motor(k.M_RIPPLE, i) * ca.sin(motor(k.M_WAVENUMBER, i) * y[i])
        if friction:
            wr = y[vel0 + i]
            tau = tau - (motor(k.M_COULOMB, i) * ca.tanh(wr / p[k.P_SMOOTHING]) + motor(k.M_VISCOUS, i) * wr)
        extra = 0.0
        if load:
            start = p[k.P_LOAD_START]
            active = motor(k.M_LOAD_STEP, i) + motor(k.M_LOAD_SINE, i) * ca.sin(p[k.P_LOAD_W] * (t - start))
            extra = ca.if_else(t >= start, active, 0.0)
        if flexible:
            kk, c = motor(k.M_STIFFNESS, i), motor(k.M_DAMPING, i)
            spring = kk * y[i] - kk * y[n + i] + c * y[2 * n + i] - c * y[3 * n + i]
            if proximal:
                rotor_force[i] = tau - spring
            else:
                dy[2 * n + i] = (tau - spring) / motor(k.M_ROTOR, i)
            force[i] = spring + extra
        else:
            force[i] = tau + extra
    if proximal:  # the encoder side's own dynamics: M_r(θ_r) θ̈_r + h_r = τ − spring
        rotor_tree = _symbolic_tree(pk.rotor_tree, p[len(pk.params) + n_link :])
        m_r, nle_r = _mass_and_nle(rotor_tree, [y[i] for i in range(n)], [y[2 * n + i] for i in range(n)])
        acc_r = _solve(m_r, [rotor_force[i] - nle_r[i] for i in range(n)])
        for i in range(n):
            dy[2 * n + i] = acc_r[i]
    link_tree = _symbolic_tree(pk.tree, pi_link)
    q0, v0 = (n, 3 * n) if flexible else (0, n)
    m, nle = _mass_and_nle(link_tree, [y[q0 + i] for i in range(n)], [y[v0 + i] for i in range(n)])
    acc = _solve(m, [force[i] - nle[i] for i in range(n)])
    for i in range(n):
        if flexible:
            dy[i], dy[n + i], dy[3 * n + i] = y[2 * n + i], y[3 * n + i], acc[i]
        else:
            dy[i], dy[n + i] = y[n + i], acc[i]
        if lag:
            dy[n_mech + i] = (u[i] - y[n_mech + i]) / p[k.P_LAG]
    function = ca.Function("ddr_plant_rhs", [t, y, u, p], [ca.vertcat(*dy)], ["t", "y", "u", "p"], ["dy"])
    return PlantModel(function, n, n_states)


def plant_jacobians(model: PlantModel) -> ca.Function:
    """(∂f/∂y, ∂f/∂u) of the plant's right-hand side at (t, y, u, p), by CasADi's automatic
    differentiation of the same expression graph the C code is printed from."""
    t, y, u, p = (ca.SX.sym(name, *model.function.size_in(i)) for i, name in enumerate("tyup"))
    dy = model.function(t, y, u, p)
    return ca.Function("ddr_plant_jacobians", [t, y, u, p], [ca.jacobian(dy, y), ca.jacobian(dy, u)])


# ----------------------------------------------------------------------------------------------
# the servo


@dataclass(frozen=True)
class ServoModel:
    """One servo tick as a CasADi function (as :func:`ddrobot.kernels.servo_step`).

    Inputs: θ (n, encoder), ref (3n: θr, θ̇r, θ̈r), v_seen (n: the v the estimators see), x_est
    (n·nx: the estimators' states, motor-major), x_dob (n), p (:func:`servo_parameters`).
    Outputs: τ (n, after the limit), v (n), d̂ (n), estimates (n·ny, motor-major: raw, filtered,
    observed, synthetic[, notch]), the feedback velocity (n), x_est' (n·nx), x_dob' (n),
    saturated (n, 1/0).
    """

    function: ca.Function
    n: int
    nx: int
    ny: int


def _lti(system: np.ndarray, coefficient: Any, buf: list, nx: int) -> list:
    """One step of [Ad Bd; Cd Dd] on buf = [x, u] (as ``kernels._lti_step``: the nonzero
    coefficients summed in ascending column order): the outputs of every row."""
    rows = []
    for r in range(system.shape[0]):
        acc = 0.0
        for c in np.flatnonzero(system[r]):
            acc = acc + coefficient[(r, int(c))] * buf[int(c)]
        rows.append(acc)
    return rows


def servo_model(sk: ServoKernel) -> ServoModel:
    """The symbolic servo tick of ``sk`` (:func:`ddrobot.kernels.servo_step`, the same order of
    operations)."""
    n = sk.tree.motor.shape[0]
    nx, has_dob = int(sk.ints[k.I_NX]), bool(sk.ints[k.I_DOB])
    est_mask = nonzeros(sk.estimator)
    dob_mask = nonzeros(sk.dob) if has_dob else np.zeros((0, 2, 3), bool)
    ny = sk.estimator.shape[1] - nx
    n_est, n_dob = int(est_mask.sum()), int(dob_mask.sum())
    n_tree = BODY_PARAMETERS * sk.tree.links.shape[0] + n
    n_p = n_est + n_dob + 3 * n + 1 + n_tree
    theta, ref, v_seen = ca.SX.sym("theta", n), ca.SX.sym("ref", 3 * n), ca.SX.sym("v_seen", n)
    x_est, x_dob, p = ca.SX.sym("x_est", n * nx), ca.SX.sym("x_dob", n), ca.SX.sym("p", n_p)

    def coefficients(mask: np.ndarray, offset: int) -> list[dict]:
        table: list[dict] = [{} for _ in range(mask.shape[0])]
        for j, (ch, r, c) in enumerate(np.argwhere(mask)):
            table[ch][(int(r), int(c))] = p[offset + j]
        return table

    est_c, dob_c = coefficients(est_mask, 0), coefficients(dob_mask, n_est)
    gains = n_est + n_dob
    select = gains + 3 * n

    def gain(row: int, i: int) -> ca.SX:  # kp (1/s²), kd (1/s), limit (N m) of motor i
        return p[gains + row * n + i]

    v, feedback, estimates, x_est_new = [], [], [], []
    for i in range(n):
        ch = 0 if est_mask.shape[0] == 1 else i
        buf = [x_est[i * nx + r] for r in range(nx)] + [theta[i], v_seen[i]]
        out = _lti(sk.estimator[ch], est_c[ch], buf, nx)
        x_est_new += out[:nx]
        estimates += out[nx:]
        vel = 0.0  # the fed-back estimate, chosen by the runtime index p[select]: exactly that output
        for j in range(ny):
            vel = vel + ca.if_else(p[select] == j, out[nx + j], 0.0)
        feedback.append(vel)
        error, rate_error = ref[i] - theta[i], ref[n + i] - vel
        v.append(ref[2 * n + i] + gain(k.S_KP, i) * error + gain(k.S_KD, i) * rate_error)
    d_hat, x_dob_new = [0.0] * n, [x_dob[i] for i in range(n)]
    if has_dob:
        for i in range(n):
            ch = 0 if dob_mask.shape[0] == 1 else i
            out = _lti(sk.dob[ch], dob_c[ch], [x_dob[i], feedback[i], v_seen[i]], 1)
            x_dob_new[i], d_hat[i] = out[0], out[1]
            v[i] = v[i] - d_hat[i]
    tree = _symbolic_tree(sk.tree, p[n_p - n_tree :])
    m, nle = _mass_and_nle(tree, [theta[i] for i in range(n)], feedback)  # M̂, ĥ + ĝ
    tau, saturated = [], []
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc = acc + m[i, j] * v[j]
        tau.append(acc + nle[i])
        saturated.append(ca.fabs(tau[i]) > gain(k.S_LIMIT, i))
    any_saturated = saturated[0]
    for s in saturated[1:]:
        any_saturated = ca.logic_or(any_saturated, s)
    clipped = [ca.fmin(ca.fmax(tau[i], -gain(k.S_LIMIT, i)), gain(k.S_LIMIT, i)) for i in range(n)]
    v_clipped = _solve(m, [clipped[i] - nle[i] for i in range(n)])  # M v = τ − h of the clipped τ
    tau_out = [ca.if_else(any_saturated, clipped[i], tau[i]) for i in range(n)]
    v_out = [ca.if_else(any_saturated, v_clipped[i], v[i]) for i in range(n)]
    outputs = [tau_out, v_out, d_hat, estimates, feedback, x_est_new, x_dob_new, saturated]
    names = ["tau", "v", "d_hat", "estimates", "feedback", "x_est_next", "x_dob_next", "saturated"]
    function = ca.Function(
        "ddr_servo_tick",
        [theta, ref, v_seen, x_est, x_dob, p],
        [ca.vertcat(*out) for out in outputs],
        ["theta", "ref", "v_seen", "x_est", "x_dob", "p"],
        names,
    )
    return ServoModel(function, n, nx, ny)
