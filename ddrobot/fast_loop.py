"""The compiled closed loop: the whole of Fig. 2 per servo tick in numba, RK4 with substeps.

One definition of the controller and of the plant: the kernels take the controller blocks' own
discrete coefficients (``VelocityEstimator.discrete``, ``DisturbanceObserver.discrete``, the
gains and torque limit of the ``MotionController``) and the ``Plant``'s own parameters (flexible
drive, friction, ripple, load, lag, limit); M(θ) and h(θ, θ̇) of the plant's arm and of the
controller's model come from their Pinocchio models through :mod:`ddrobot.fast_dynamics`. The
readable loop (``Plant.rhs`` + ``ServoController.step`` under the same RK4, ``sim.engine =
"python"``) is the reference the tests hold it to (1e-12).

The tick, as the readable loop runs it: read the encoder, step the estimators and the motion
controller, queue the torque through the computation delay, clip it, log, then integrate the
plant over the servo period with the torque held (zero-order hold) by ``substeps`` classical RK4
steps, friction, ripple and load evaluated at every stage. Units: s, rad, rad/s, N m.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers import ServoController
from controllers.velocity import ESTIMATES
from ddrobot import kernels as k
from ddrobot.fast_dynamics import tree_of
from ddrobot.kernels import PlantKernel, ServoKernel
from ddrobot.model import RobotModel
from ddrobot.plant import Plant
from ddrobot.sensors import Encoder

__all__ = ["CHUNK", "LOGGED", "noise_stream", "plant_kernel", "servo_kernel"]

LOGGED = (
    "theta_rotor", "dtheta_rotor", "theta_link", "dtheta_link", "theta_encoder",
    *(f"velocity_{name}" for name in ESTIMATES), "velocity_feedback",
    "v", "d_hat", "tau", "tau_applied", "ddtheta_link",
)  # fmt: skip
"""Per-motor signals the kernel logs each tick, in the order of its log array's first axis."""
CHUNK = 500  # ticks per kernel call: the progress bar moves between calls


def _per_motor(value: Any, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (n,)))


def plant_kernel(plant: Plant) -> PlantKernel:
    """Kernel data of a plant (its own parameters; raises UnsupportedModel for exotic joints)."""
    n, p = plant.n, plant.params
    flex, fr, rp, ld = plant.flex, p.friction, p.ripple, p.load
    params = np.zeros(k.PLANT_MOTOR + k.PLANT_ROWS * n)
    rows = params[k.PLANT_MOTOR :].reshape(k.PLANT_ROWS, n)
    params[k.P_N_MECH], params[k.P_LAG], params[k.P_SMOOTHING] = plant.n_mech, p.current_lag_s, 1.0
    params[k.P_PROXIMAL] = float(plant.rotor_model is not None)
    rows[k.M_ROTOR] = _per_motor(plant.rotor_inertia, n)
    rows[k.M_LIMIT] = np.inf if p.torque_limit is None else _per_motor(p.torque_limit, n)
    if flex is not None:
        params[k.P_FLEXIBLE] = 1.0
        rows[k.M_STIFFNESS], rows[k.M_DAMPING] = _per_motor(flex.stiffness, n), _per_motor(flex.damping, n)
    if fr is not None:
        params[k.P_FRICTION], params[k.P_SMOOTHING] = 1.0, fr.smoothing
        rows[k.M_COULOMB], rows[k.M_VISCOUS] = _per_motor(fr.coulomb, n), _per_motor(fr.viscous, n)
    if rp is not None:
        params[k.P_RIPPLE] = 1.0
        rows[k.M_RIPPLE], rows[k.M_WAVENUMBER] = _per_motor(rp.amplitude, n), _per_motor(rp.wavenumber, n)
    if ld is not None:
        params[k.P_LOAD], params[k.P_LOAD_START], params[k.P_LOAD_W] = 1.0, ld.start_s, ld.sine_frequency
        rows[k.M_LOAD_STEP] = _per_motor(ld.step, n)
        rows[k.M_LOAD_SINE] = 0.0 if ld.sine_amplitude is None else _per_motor(ld.sine_amplitude, n)
    tree = tree_of(plant.link_model)
    rotor_tree = tree if plant.rotor_model is None else tree_of(plant.rotor_model)
    return PlantKernel(tree, params, rotor_tree)


def servo_kernel(servo: ServoController, n: int) -> ServoKernel:
    """Kernel data of a servo controller whose motion controller's dynamics is a RobotModel."""
    est, motion = servo.estimator, servo.motion
    if not isinstance(motion.dynamics, RobotModel):
        raise TypeError("servo_kernel: the motion controller's dynamics must be a RobotModel")
    dob, limit = motion.dob, motion.torque_limit
    gains = np.empty((3, n))
    gains[k.S_KP], gains[k.S_KD] = _per_motor(motion.gains.kp, n), _per_motor(motion.gains.kd, n)
    gains[k.S_LIMIT] = np.inf if limit is None else _per_motor(limit, n)
    ints = np.zeros(4, dtype=np.int64)
    ints[k.I_NX], ints[k.I_SELECT] = est.discrete.nx, est._select
    ints[k.I_NOTCH], ints[k.I_DOB] = est.notch is not None, dob is not None
    estimator = np.ascontiguousarray(est.discrete._S)
    dob_system = np.zeros((1, 2, 3)) if dob is None else np.ascontiguousarray(dob.discrete._S)
    return ServoKernel(
        tree_of(motion.dynamics),
        estimator,
        k.nonzero_columns(estimator),
        dob_system,
        k.nonzero_columns(dob_system),
        gains,
        ints,
    )


def noise_stream(encoder: Encoder, n_ticks: int, n: int) -> np.ndarray:
    """The encoder noise draws of a run (standard normal, (n_ticks, n)): the same stream that
    ``n_ticks`` calls of :meth:`Encoder.read` consume."""
    if encoder.noise_counts > 0:
        return encoder.rng().standard_normal((n_ticks, n))
    return np.zeros((1, n))
