"""The servo controller of Fig. 2: velocity estimators feeding the motion controller."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ._common import replay
from .discretize import LTIState
from .motion import MotionController, MotionState
from .velocity import VelocityEstimates, VelocityEstimator

__all__ = ["ControlOutput", "ServoController", "ServoState"]


class ControlOutput(NamedTuple):
    """One servo tick: the :class:`~controllers.MotionOutput` fields plus all velocity estimates.

    Attributes
    ----------
    tau : motor torques after saturation (N m), shape (n,).
    v : unit-inertia acceleration of the applied torque (rad/s²).
    d_hat : disturbance estimate (rad/s²).
    saturated : True where the torque limit clipped.
    velocity : every velocity estimate, including the fed-back one.
    """

    tau: np.ndarray
    v: np.ndarray
    d_hat: np.ndarray
    saturated: np.ndarray
    velocity: VelocityEstimates


@dataclass(eq=False)
class ServoState:
    """Mutable state of a :class:`ServoController`: estimator and motion-controller states, and
    the v of the torques computed but not yet applied (``delay_samples`` of them, oldest first)."""

    estimator: LTIState
    motion: MotionState
    in_flight: deque[np.ndarray] = field(default_factory=deque)


@dataclass(frozen=True, eq=False)
class ServoController:
    """Encoder angle in, torque out: the per-tick composition of Fig. 2.

    Each tick the estimators see the encoder angle and the v of the torque that acted on the
    plant over the last period (kept in the motion state, like the disturbance observer's input),
    then the motion controller computes the torque from the selected feedback velocity. With a
    computation delay of d periods the torque computed at tick k reaches the plant at tick k + d,
    so the observers get the v of tick k − 1 − d: a drive knows its own delay.

    Parameters
    ----------
    estimator : VelocityEstimator
        Velocity estimators and the selected feedback variant.
    motion : MotionController
        Computed-torque controller (with its optional disturbance observer).
    delay_samples : int
        The computation delay between a torque's computation and its application that the servo
        accounts for, servo periods (≥ 0; 0: the observers get the v of the previous tick).
    """

    estimator: VelocityEstimator
    motion: MotionController
    delay_samples: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.delay_samples, bool) or not isinstance(self.delay_samples, int) or (
            self.delay_samples < 0
        ):
            raise ValueError(
                f"ServoController: delay_samples = {self.delay_samples!r} must be a whole number ≥ 0"
            )
        dob = self.motion.dob
        if dob is not None and dob.dt != self.estimator.dt:
            raise ValueError(
                f"ServoController: motion.dob.dt must equal estimator.dt = {self.estimator.dt} s, "
                f"got {dob.dt} s"
            )

    @property
    def dt(self) -> float:
        """Servo period (s)."""
        return self.estimator.dt

    def reset(self, theta0: ArrayLike) -> ServoState:
        """Fresh state at rest at encoder angle ``theta0`` (rad, one per motor)."""
        theta0 = np.atleast_1d(np.asarray(theta0, dtype=float))
        in_flight = deque(np.zeros_like(theta0) for _ in range(self.delay_samples))
        return ServoState(self.estimator.reset(theta0), self.motion.reset(np.zeros_like(theta0)), in_flight)

    def step(
        self,
        state: ServoState,
        theta: np.ndarray,
        theta_r: np.ndarray,
        dtheta_r: np.ndarray,
        ddtheta_r: np.ndarray,
    ) -> ControlOutput:
        """One servo tick from the encoder angle ``theta`` (rad) and the reference angle (rad),
        velocity (rad/s) and acceleration (rad/s²); arrays of shape (n,)."""
        if self.delay_samples:  # v_prev becomes the v of the torque applied over the last period
            state.in_flight.append(state.motion.v_prev)
            state.motion.v_prev = state.in_flight.popleft()
        velocity = self.estimator.step(state.estimator, theta, state.motion.v_prev)
        out = self.motion.step(state.motion, theta, velocity.feedback, theta_r, dtheta_r, ddtheta_r)
        return ControlOutput(out.tau, out.v, out.d_hat, out.saturated, velocity)

    def run(
        self,
        theta: ArrayLike,
        theta_r: ArrayLike,
        dtheta_r: ArrayLike,
        ddtheta_r: ArrayLike,
        state: ServoState | None = None,
    ) -> ControlOutput:
        """Replay logged encoder angles and references (N, n) through ``step``; ``state``
        defaults to ``reset(theta[0])``."""
        series = [np.asarray(s, dtype=float) for s in (theta, theta_r, dtheta_r, ddtheta_r)]
        state = self.reset(series[0][0]) if state is None else state
        return replay(self.step, state, series)
