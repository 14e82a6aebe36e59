"""Pinocchio's rigid-body model evaluated inside compiled kernels (the fast loop's dynamics).

The fast closed loop (:mod:`ddrobot.fast_loop`) needs M(θ) and h(θ, θ̇) at every Runge–Kutta
stage, eight times per servo tick. A call into Pinocchio from Python costs ≈ 0.6 µs of binding
overhead (``ddrobot bench``), more than the whole tick budget allows, so the kernels evaluate the
*same* kinematic tree that Pinocchio built from the URDF — its parents, joint placements, joint
axes, mimic couplings and body inertias (payload and mass scaling already applied), read from the
``pin.Model`` — with the recursive Newton–Euler algorithm (Featherstone's RNEA, the one
``pin.rnea`` implements). :func:`tree_of` checks the result against ``pin.crba`` and
``pin.nonLinearEffects`` at random configurations before a kernel may use it, and refuses a model
it cannot reproduce (non-revolute joints). Units: rad, rad/s, N m, kg m².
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
    _MASS,
    _OFFSET,
    _POS,
    _ROT,
    _SCALE,
    Tree,
    mass_and_bias,
    workspace,
)
from ddrobot.model import RobotModel

__all__ = ["UnsupportedModel", "tree_of"]

_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}
CHECK_TOLERANCE = 1e-11  # relative agreement with Pinocchio required of the compiled tree


class UnsupportedModel(InputError):
    """The robot has joints the compiled dynamics do not implement (only revolute and mimic)."""


def _joint_axis(joint: pin.JointModel) -> tuple[float, float, float]:
    name = joint.shortname()
    for key, axis in _AXES.items():
        if name == f"JointModel{key}":
            return axis
    if name == "JointModelRevoluteUnaligned":
        return tuple(float(a) for a in joint.extract().axis)  # type: ignore[return-value]
    raise UnsupportedModel(
        f"robot.urdf: joint type {name} is not supported by the compiled loop (revolute and mimic "
        'joints only); use sim.engine = "python"'
    )


def tree_of(model: RobotModel, check: bool = True) -> Tree:
    """The compiled-kernel form of a RobotModel's Pinocchio model.

    With ``check`` the tree's M(θ) and h(θ, θ̇) + g(θ) are compared with Pinocchio's at five
    random configurations; a disagreement above 1e-11 (relative) raises. The checked tree is kept
    with the (immutable) model.
    """
    cached = getattr(model, "_compiled_tree", None)
    if cached is not None:
        return cached
    pm = model.pin_model
    mimicked = dict(zip(pm.mimicking_joints, pm.mimicked_joints, strict=True))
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
        row[_AXIS : _AXIS + 3] = _joint_axis(driver)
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
    rng = np.random.default_rng(0)
    n = model.nq
    m_out, h_out = np.empty((n, n)), np.empty(n)
    work = workspace(tree)
    for _ in range(5):
        theta, dtheta = rng.uniform(-3, 3, n), rng.uniform(-5, 5, n)
        m_ref, h_ref = model.dynamics(theta, dtheta)
        mass_and_bias(tree, theta, dtheta, True, m_out, h_out, work)
        scale = np.abs(m_ref).max() * (1 + np.abs(dtheta).max() ** 2)
        err = max(np.abs(m_out - m_ref).max(), np.abs(h_out - h_ref).max())
        if not err <= CHECK_TOLERANCE * scale:
            raise UnsupportedModel(
                f"robot.urdf: the compiled dynamics differ from Pinocchio's by {err:.3g} (relative "
                f'{err / scale:.3g}); use sim.engine = "python"'
            )
