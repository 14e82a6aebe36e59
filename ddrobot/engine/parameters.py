"""The runtime inputs of the generated engine and the structure it is built for.

What a sweep or a tuning varies enters the generated code as a parameter vector at run time
(:func:`plant_parameters`, :func:`servo_parameters`); what the code is specialized to is the
structure (:func:`plant_structure`, :func:`servo_structure`), the key of a build in the cache.
This module needs no CasADi: a cached build is found and fed without building the symbolic model.
"""

from __future__ import annotations

import numpy as np

from ddrobot import kernels as k
from ddrobot.kernels import PlantKernel, ServoKernel, Tree

__all__ = [
    "BODY_PARAMETERS",
    "inertial_parameters",
    "nonzeros",
    "plant_parameters",
    "plant_structure",
    "servo_parameters",
    "servo_structure",
]

BODY_PARAMETERS = 10  # per body: mass, centre of mass (3), inertia about it (xx, xy, xz, yy, yz, zz)

_STRUCTURE_COLUMNS = np.r_[k._ROT : k._ROT + 9, k._POS : k._POS + 3, k._AXIS : k._AXIS + 3, k._SCALE,
                           k._OFFSET, k._KIND]  # fmt: skip


def _tree_structure(tree: Tree) -> tuple:
    """What a build of ``tree``'s dynamics is specialized to: parents, coordinates, placements,
    axes, mimic scalings and offsets, joint kinds, T and gravity (not the inertias)."""
    n = tree.motor.shape[0]
    return (
        tree.links.tolist(),
        tree.bodies[:, _STRUCTURE_COLUMNS].tolist(),
        tree.motor[:, :n].tolist(),
        tree.gravity.tolist(),
    )


def inertial_parameters(tree: Tree) -> np.ndarray:
    """The runtime inertial parameters of ``tree``: per body mass (kg), centre of mass (m, 3, in
    the joint frame) and the 6 unique entries of the inertia about it (kg m²), then the rotor
    inertia of each motor (kg m²; kg on a prismatic axis)."""
    b = tree.bodies
    inertia = b[:, k._INERTIA : k._INERTIA + 9][:, [0, 1, 2, 4, 5, 8]]
    per_body = np.column_stack([b[:, k._MASS], b[:, k._COM : k._COM + 3], inertia])
    n = tree.motor.shape[0]
    return np.concatenate([per_body.ravel(), tree.motor[:, n]])


def plant_structure(pk: PlantKernel, n_states: int) -> tuple:
    """The structural part of a plant kernel: the constants its generated code is built for."""
    p = pk.params
    flags = tuple(bool(p[i] > 0) for i in (k.P_FLEXIBLE, k.P_FRICTION, k.P_RIPPLE, k.P_LOAD, k.P_LAG,
                                           k.P_PROXIMAL))  # fmt: skip
    rotor = _tree_structure(pk.rotor_tree) if flags[-1] else None
    return (pk.tree.motor.shape[0], n_states, flags, _tree_structure(pk.tree), rotor)


def plant_parameters(pk: PlantKernel) -> np.ndarray:
    """The runtime parameter vector of a plant kernel (float64, C-contiguous)."""
    parts = [pk.params, inertial_parameters(pk.tree)]
    if pk.params[k.P_PROXIMAL] > 0:
        parts.append(inertial_parameters(pk.rotor_tree))
    return np.ascontiguousarray(np.concatenate(parts), dtype=float)


def nonzeros(system: np.ndarray) -> np.ndarray:
    return np.asarray(system != 0.0)


def servo_structure(sk: ServoKernel) -> tuple:
    """The structural part of a servo kernel: the constants its generated code is built for."""
    ints = sk.ints.copy()
    ints[k.I_SELECT] = -1  # the fed-back estimate is a runtime input: every variant shares a build
    return (
        sk.tree.motor.shape[0],
        ints.tolist(),
        sk.estimator.shape,
        nonzeros(sk.estimator).tolist(),
        nonzeros(sk.dob).tolist() if sk.ints[k.I_DOB] else None,
        _tree_structure(sk.tree),
    )


def servo_parameters(sk: ServoKernel) -> np.ndarray:
    """The runtime parameter vector of a servo kernel: the estimators' and the DOB's nonzero
    coefficients, kp (1/s²), kd (1/s), the torque limit (N m, inf = none) per motor, the index of
    the fed-back estimate (raw 0, filtered 1, observed 2, synthetic 3, notch 4), then the controller
    model's inertial parameters."""
    dob = sk.dob[nonzeros(sk.dob)] if sk.ints[k.I_DOB] else np.zeros(0)
    select = np.array([float(sk.ints[k.I_SELECT])])
    estimator = sk.estimator[nonzeros(sk.estimator)]
    parts = [estimator, dob, sk.gains.ravel(), select, inertial_parameters(sk.tree)]
    return np.ascontiguousarray(np.concatenate(parts), dtype=float)
