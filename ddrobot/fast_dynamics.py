"""Pinocchio's rigid-body model evaluated inside compiled kernels (the fast loop's dynamics).

The fast closed loop (:mod:`ddrobot.fast_loop`) needs M(θ) and h(θ, θ̇) at every Runge–Kutta
stage, eight times per servo tick. A call into Pinocchio from Python costs ≈ 0.6 µs of binding
overhead (``ddrobot bench``), more than the whole tick budget allows, so the kernels evaluate the
*same* kinematic tree that Pinocchio built from the URDF — its parents, joint placements, joint
axes, mimic couplings and body inertias (payload and mass scaling already applied), read from the
``pin.Model`` — with the recursive Newton–Euler algorithm (Featherstone's RNEA, the one
``pin.rnea`` implements). Revolute and prismatic joints (aligned or not) and mimic joints of
either kind are implemented; :func:`tree_of` checks the result against ``pin.crba`` and
``pin.nonLinearEffects`` at random configurations before a kernel may use it, and refuses a model
it cannot reproduce (any other joint: continuous, spherical, planar, floating, helical, ...).
Units: rad, rad/s, N m, kg m² at a revolute joint; m, m/s, N, kg at a prismatic one.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ddrobot.errors import InputError
from ddrobot.kernels import (
    _AXIS,
    _BODY_COLUMNS,
    _COM,
    _INERTIA,
    _KIND,
    _MASS,
    _OFFSET,
    _POS,
    _PRISMATIC,
    _REVOLUTE,
    _ROT,
    _SCALE,
    Tree,
    mass_and_bias,
    workspace,
)
from ddrobot.model import RobotModel

__all__ = ["UnsupportedModel", "tree_of"]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
_KINDS = {"R": _REVOLUTE, "P": _PRISMATIC}
_UNALIGNED = {"JointModelRevoluteUnaligned": _REVOLUTE, "JointModelPrismaticUnaligned": _PRISMATIC}
CHECK_TOLERANCE = 1e-11  # relative agreement with Pinocchio required of the compiled tree
PRISMATIC_RANGE = 0.5  # m: the check's configurations of a prismatic coordinate (rad: ±3)


class UnsupportedModel(InputError):
    """The robot has joints the compiled dynamics do not implement (only revolute, prismatic and
    their mimic joints)."""


def _unsupported(pm: pin.Model, j: int, what: str) -> UnsupportedModel:
    return UnsupportedModel(
        f"robot.urdf: joint {pm.names[j]!r} is {what}, not supported by the compiled loop "
        '(revolute, prismatic and mimic joints only); use sim.engine = "python"'
    )


def _joint_motion(pm: pin.Model, data: pin.Data, j: int) -> tuple[float, tuple[float, float, float]]:
    """The kind (``_REVOLUTE`` or ``_PRISMATIC``) and unit axis of joint j, in its own frame.

    A mimic joint has its own kind and axis (Panda's finger_joint2 slides along −y while the
    finger_joint1 it mimics slides along +y): Pinocchio does not name the joint it wraps, so they
    are read from its motion subspace S = scaling · S_own (``data`` after a forward kinematics).
    """
    joint = pm.joints[j]
    name = joint.shortname()
    if name in _UNALIGNED:
        return _UNALIGNED[name], tuple(float(a) for a in joint.extract().axis)  # type: ignore[return-value]
    key = name.removeprefix("JointModel")
    if len(key) == 2 and key[0] in _KINDS and key[1] in _AXES:
        return _KINDS[key[0]], _AXES[key[1]]
    if name.startswith("JointModelRUB"):
        raise _unsupported(pm, j, f"of type {name} (a continuous joint: nq = 2, nv = 1)")
    if name != "JointModelMimic":
        raise _unsupported(pm, j, f"of type {name}")
    mimic = joint.extract()
    if mimic.scaling == 0.0:  # S = 0: the driver's kind and axis (the check tells if wrong)
        return _joint_motion(pm, data, pm.mimicked_joints[list(pm.mimicking_joints).index(j)])
    motion = np.asarray(data.joints[j].S, dtype=float).ravel() / mimic.scaling  # (linear, angular)
    for kind, part, other in ((_REVOLUTE, motion[3:], motion[:3]), (_PRISMATIC, motion[:3], motion[3:])):
        if np.abs(other).max() < 1e-12 and abs(np.linalg.norm(part) - 1.0) < 1e-12:
            return kind, tuple(float(a) for a in part)  # type: ignore[return-value]
    what = f"a mimic joint of a type other than revolute or prismatic (S = {np.round(motion, 6).tolist()})"
    raise _unsupported(pm, j, what)


def tree_of(model: RobotModel, check: bool = True) -> Tree:
    """The compiled-kernel form of a RobotModel's Pinocchio model.

    With ``check`` the tree's M(θ) and h(θ, θ̇) + g(θ) are compared with Pinocchio's at five
    random configurations; a disagreement above 1e-11 (relative) raises. The checked tree is kept
    with the (immutable) model. Raises :class:`UnsupportedModel` (one line naming the joint and
    its type) for a joint other than revolute, prismatic or a mimic of either.
    """
    cached = getattr(model, "_compiled_tree", None)
    if cached is not None:
        return cached
    pm = model.pin_model
    mimicked = dict(zip(pm.mimicking_joints, pm.mimicked_joints, strict=True))
    data = pm.createData()
    pin.forwardKinematics(pm, data, pin.neutral(pm))  # the mimic joints' S
    links = np.empty((pm.njoints - 1, 2), np.int64)
    bodies = np.zeros((pm.njoints - 1, _BODY_COLUMNS))
    for j in range(1, pm.njoints):
        b, joint, row = j - 1, pm.joints[j], bodies[j - 1]
        driver = pm.joints[mimicked[j]] if j in mimicked else joint
        if j in mimicked:
            mimic = joint.extract()
            row[_SCALE], row[_OFFSET] = mimic.scaling, mimic.offset
        else:
            row[_SCALE] = 1.0
        links[b] = pm.parents[j] - 1, driver.idx_v
        row[_KIND], row[_AXIS : _AXIS + 3] = _joint_motion(pm, data, j)
        row[_ROT : _ROT + 9] = pm.jointPlacements[j].rotation.ravel()
        row[_POS : _POS + 3] = pm.jointPlacements[j].translation
        row[_MASS] = pm.inertias[j].mass
        row[_COM : _COM + 3] = pm.inertias[j].lever
        row[_INERTIA : _INERTIA + 9] = pm.inertias[j].inertia.ravel()
    tree = Tree(
        links,
        bodies,
        np.ascontiguousarray(np.column_stack([model.T, model.rotor_inertia]), dtype=float),
        np.array(pm.gravity.linear, dtype=float),
    )
    if check:
        _check_against_pinocchio(model, tree)
        model._compiled_tree = tree
    return tree


def _check_against_pinocchio(model: RobotModel, tree: Tree) -> None:
    """Raise UnsupportedModel unless the tree's M and h + g equal ``model.dynamics`` to
    CHECK_TOLERANCE (relative to |M| (1 + |θ̇|²) and |h + g|) at five random configurations:
    θ within ±3 rad, θ̇ within ±5 rad/s for a motor whose coordinate (in q) is revolute, ±0.5 m
    and ±1 m/s for a prismatic one."""
    rng = np.random.default_rng(0)
    n = model.nq
    m_out, h_out = np.empty((n, n)), np.empty(n)
    work = workspace(tree)
    prismatic = np.zeros(n, bool)  # the kind of each coordinate's own joint (not its mimics')
    for j in range(1, model.pin_model.njoints):
        if model.pin_model.joints[j].nv == 1:
            prismatic[tree.links[j - 1, 1]] = tree.bodies[j - 1, _KIND] == _PRISMATIC
    reach, rate = np.where(prismatic, PRISMATIC_RANGE, 3.0), np.where(prismatic, 1.0, 5.0)
    for _ in range(5):
        theta, dtheta = rng.uniform(-reach, reach), rng.uniform(-rate, rate)
        m_ref, h_ref = model.dynamics(theta, dtheta)
        mass_and_bias(tree, theta, dtheta, True, m_out, h_out, work)
        scale = max(np.abs(m_ref).max() * (1 + np.abs(dtheta).max() ** 2), np.abs(h_ref).max())
        err = max(np.abs(m_out - m_ref).max(), np.abs(h_out - h_ref).max())
        if not err <= CHECK_TOLERANCE * scale:
            raise UnsupportedModel(
                f"robot.urdf: the compiled dynamics differ from Pinocchio's by {err:.3g} (relative "
                f'{err / scale:.3g}); use sim.engine = "python"'
            )
