"""What every robot move's reference shares: the tool frame's positions along it, the check of
its sample times and of the URDF's joint limits, and the table keys of the moves for any robot.

Below :mod:`ddrobot.moves` (which dispatches the kinds), :mod:`ddrobot.cartesian` and
:mod:`ddrobot.excitation`, which all use it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ddrobot.errors import InputError
from ddrobot.fast_dynamics import tree_of
from ddrobot.kernels import frame_origins
from ddrobot.model import RobotModel
from ddrobot.trajectory import Reference

__all__ = ["JOINT_KEYS", "LIFT_KEYS", "LIMIT_MARGIN", "check_limits", "sample_times", "tool_positions"]

LIFT_KEYS = ("z_start", "z_end")
JOINT_KEYS = (
    "kind",
    "start",
    "end",
    "profile",
    "duration_s",
    "v_max",
    "a_max",
    "j_max",
    "settle_s",
    "sequence",
)
LIMIT_MARGIN = 1e-9  # rad or m: a reference this close to a joint limit is on it, not past it


def tool_positions(robot: RobotModel, theta: np.ndarray) -> np.ndarray:
    """The tool frame's origin (N, 3), m, at motor positions ``theta`` (N, n): forward kinematics
    in the compiled tree (``kernels.frame_origins``; Pinocchio's ``framesForwardKinematics`` to
    rounding, at a tenth of its cost a sample)."""
    pm = robot.pin_model
    frame = pm.frames[pm.getFrameId(robot.spec.tool_frame)]
    theta = np.ascontiguousarray(theta, dtype=float).reshape(-1, robot.nq)
    out = np.empty((len(theta), 3))
    placement = np.array(frame.placement.translation, dtype=float)
    frame_origins(tree_of(robot), theta, int(frame.parentJoint) - 1, placement, out)
    return out


def sample_times(t: np.ndarray) -> np.ndarray:
    """``t`` as a float array, or an InputError unless it is a 1-D array of finite times (s)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise InputError(
            f"t: an array of shape {t.shape} is not allowed; give a 1-D array of finite times (s)"
        )
    return t


def check_limits(ref: Reference, robot: RobotModel) -> None:
    """InputError unless the reference keeps every joint inside the URDF's position and velocity
    limits and the joints' rigid-body torques along it (RNEA, N m; N on a prismatic axis) inside
    its effort limits. (The motors' own torque limits are the plant's: a run may saturate them.)"""
    lower, upper, velocity, effort = robot.joint_limits()
    q, dq = ref.theta @ robot.T.T, ref.dtheta @ robot.T.T
    names = robot.motor_names
    for j in range(robot.nq):
        for bad, what, bound in (
            (q[:, j] < lower[j] - LIMIT_MARGIN, "below its lower position limit", lower[j]),
            (q[:, j] > upper[j] + LIMIT_MARGIN, "above its upper position limit", upper[j]),
            (np.abs(dq[:, j]) > velocity[j] * (1 + 1e-9), "faster than its velocity limit", velocity[j]),
        ):
            if np.any(bad):
                k = int(np.argmax(bad))
                value = dq[k, j] if "velocity" in what else q[k, j]
                raise InputError(
                    f"trajectory: joint {names[j]!r} goes {what} {bound:g} {robot.units[j]}"
                    f"{'/s' if 'velocity' in what else ''} at t = {ref.t[k]:.4g} s ({value:.6g}); "
                    "change the move or the URDF's <limit>"
                )
    stride = max(1, len(ref.t) // 400)  # a smooth move's torque peaks are well sampled at 400 points
    pm, data = robot.pin_model, robot.pin_model.createData()
    ddq = ref.ddtheta @ robot.T.T
    for k in range(0, len(ref.t), stride):
        tau = pin.rnea(pm, data, q[k], dq[k], ddq[k])  # the joints' torques (N m) and forces (N)
        over = np.abs(tau) > effort * (1 + 1e-9)
        if np.any(over):
            j = int(np.argmax(over))
            unit = "N" if robot.joint_kinds[j] == "prismatic" else "N m"
            raise InputError(
                f"trajectory: joint {names[j]!r} needs {tau[j]:.4g} {unit} at t = {ref.t[k]:.4g} s, above "
                f"its effort limit {effort[j]:g} {unit}; slow the move or change the URDF's <limit>"
            )
