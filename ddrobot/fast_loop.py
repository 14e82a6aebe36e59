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
from ddrobot.fast_dynamics import tree_of
from ddrobot.kernels import PlantKernel, ServoKernel
from ddrobot.model import RobotModel
from ddrobot.plant import Plant
from ddrobot.sensors import Encoder

__all__ = ["CHUNK", "LOGGED", "compile_kernels", "noise_stream", "plant_kernel", "servo_kernel"]

LOGGED = (
    "theta_rotor", "dtheta_rotor", "theta_link", "dtheta_link", "theta_encoder", "velocity_raw",
    "velocity_filtered", "velocity_observed", "velocity_synthetic", "velocity_notch", "velocity_feedback",
    "v", "d_hat", "tau", "tau_applied", "ddtheta_link",
)  # fmt: skip
"""Per-motor signals the kernel logs each tick, in the order of its log array's first axis."""
_SIGNAL = {name: i for i, name in enumerate(LOGGED)}
CHUNK = 500  # ticks per kernel call: the progress bar moves between calls


def _per_motor(value: Any, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (n,)))


def plant_kernel(plant: Plant) -> PlantKernel:
    """Kernel data of a plant (its own parameters; raises UnsupportedModel for exotic joints)."""
    n, p = plant.n, plant.params
    zero = np.zeros(n)
    flex, fr, rp, ld = plant.flex, p.friction, p.ripple, p.load
    sine = None if ld is None else ld.sine_amplitude
    return PlantKernel(
        tree=tree_of(plant.link_model),
        flexible=flex is not None,
        n_mech=plant.n_mech,
        stiffness=zero if flex is None else _per_motor(flex.stiffness, n),
        damping=zero if flex is None else _per_motor(flex.damping, n),
        rotor_inertia=_per_motor(plant.rotor_inertia, n),
        friction=fr is not None,
        coulomb=zero if fr is None else _per_motor(fr.coulomb, n),
        viscous=zero if fr is None else _per_motor(fr.viscous, n),
        smoothing=1.0 if fr is None else float(fr.smoothing),
        ripple=rp is not None,
        ripple_amplitude=zero if rp is None else _per_motor(rp.amplitude, n),
        ripple_cycles=0.0 if rp is None else float(rp.cycles_per_rev),
        load=ld is not None,
        load_step=zero if ld is None else _per_motor(ld.step, n),
        load_start=0.0 if ld is None else float(ld.start_s),
        load_sine=zero if sine is None else _per_motor(sine, n),
        load_frequency=0.0 if ld is None else float(ld.sine_frequency),
        lag=float(p.current_lag_s),
        limit=np.full(n, np.inf) if p.torque_limit is None else _per_motor(p.torque_limit, n),
    )


def servo_kernel(servo: ServoController, n: int) -> ServoKernel:
    """Kernel data of a servo controller whose motion controller's dynamics is a RobotModel."""
    est, motion = servo.estimator, servo.motion
    if not isinstance(motion.dynamics, RobotModel):
        raise TypeError("servo_kernel: the motion controller's dynamics must be a RobotModel")
    dob = motion.dob
    limit = motion.torque_limit
    return ServoKernel(
        tree=tree_of(motion.dynamics),
        estimator=np.ascontiguousarray(est.discrete._S),
        nx=est.discrete.nx,
        select=est._select,
        notch=est.notch is not None,
        dob=dob is not None,
        dob_system=np.zeros((1, 2, 3)) if dob is None else np.ascontiguousarray(dob.discrete._S),
        kp=_per_motor(motion.gains.kp, n),
        kd=_per_motor(motion.gains.kd, n),
        limit=np.full(n, np.inf) if limit is None else _per_motor(limit, n),
    )


def compile_kernels() -> float:
    """Compile (or load from numba's on-disk cache) the loop's kernels; returns the seconds taken.

    Call once in a parent process before starting workers, so they find the cache warm.
    """
    import time

    from ddrobot import scenario as sc
    from ddrobot.simulation import simulate

    t0 = time.perf_counter()
    simulate(sc.resolve(sc.load(), {"trajectory.duration_s": 0.01, "trajectory.settle_s": 0.0}))
    return time.perf_counter() - t0


def noise_stream(encoder: Encoder, n_ticks: int, n: int) -> np.ndarray:
    """The encoder noise draws of a run (standard normal, (n_ticks, n)): the same stream that
    ``n_ticks`` calls of :meth:`Encoder.read` consume."""
    if encoder.noise_counts > 0:
        return encoder.rng().standard_normal((n_ticks, n))
    return np.zeros((1, n))
