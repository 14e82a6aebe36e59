"""Motion controller: computed torque with PD compensation and disturbance observers (eqs. 8-9)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ._common import check_param, replay
from .discretize import LTIState
from .dob import DisturbanceObserver

__all__ = ["Dynamics", "Gains", "MotionController", "MotionOutput", "MotionState"]


class Dynamics(Protocol):
    """The controller's rigid-body model in motor coordinates (any object with these methods).

    An object that also has ``gravity(theta)`` (N m, shape (n,)) gets gravity compensated:
    the nonlinear effects h + g, Pinocchio's ``nle``.
    """

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        """Inertia matrix M(theta) (kg m², shape (n, n)) at motor angles ``theta`` (rad)."""
        ...

    def bias(self, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """Centripetal and Coriolis torques h(theta, dtheta) (N m, shape (n,))."""
        ...


@dataclass(frozen=True, eq=False)
class Gains:
    """PD gains per motor of the unit-inertia error dynamics ``e'' + kd e' + kp e = 0``.

    Parameters
    ----------
    kp : float or array_like of shape (n,)
        Proportional gain (1/s²), >= 0.
    kd : float or array_like of shape (n,)
        Derivative gain (1/s), >= 0.
    """

    kp: ArrayLike
    kd: ArrayLike

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", check_param("Gains", "kp", self.kp, "1/s²", allow_zero=True))
        object.__setattr__(self, "kd", check_param("Gains", "kd", self.kd, "1/s", allow_zero=True))

    @classmethod
    def from_bandwidth(cls, omega_n: ArrayLike, zeta: ArrayLike = 1.0) -> Gains:
        """Gains placing the error poles at natural frequency ``omega_n`` (rad/s) and damping
        ``zeta``: ``kp = omega_n²``, ``kd = 2 zeta omega_n``."""
        omega_n = check_param("Gains", "omega_n", omega_n, "rad/s")
        zeta = check_param("Gains", "zeta", zeta, "(dimensionless)")
        return cls(omega_n**2, 2.0 * zeta * omega_n)


class MotionOutput(NamedTuple):
    """One tick of the motion controller, arrays of shape (n,) (or (N, n) from ``run``).

    Attributes
    ----------
    tau : motor torques after saturation (N m).
    v : unit-inertia acceleration of the applied torque (rad/s²): the control law's v, or
        ``M^-1 (tau - h)`` when a torque saturated. The observers receive it on the next tick.
    d_hat : disturbance estimate subtracted from v (rad/s²); 0 without a disturbance observer.
    saturated : True where the torque limit clipped the torque.
    """

    tau: np.ndarray
    v: np.ndarray
    d_hat: np.ndarray
    saturated: np.ndarray


@dataclass(eq=False)
class MotionState:
    """Mutable state of a :class:`MotionController`.

    Attributes
    ----------
    v_prev : ndarray, shape (n,)
        v of the previous tick (rad/s²), the input of the observers this tick.
    dob : LTIState or None
        Disturbance-observer state.
    """

    v_prev: np.ndarray
    dob: LTIState | None


@dataclass(frozen=True, eq=False)
class MotionController:
    """Computed-torque motion controller of Fig. 3, eqs. (8)-(9)::

        tau = M(theta) v + h(theta, dtheta_s) + g(theta)
        v   = ddtheta_r + kp (theta_r - theta) + kd (dtheta_r - dtheta_s) - d_hat

    with theta the encoder angle, dtheta_s the feedback velocity and d_hat the disturbance
    observer's estimate (from dtheta_s and v of the previous tick).

    Parameters
    ----------
    dynamics : Dynamics
        Any object with ``mass_matrix(theta)`` and ``bias(theta, dtheta)``; with ``gravity(theta)``
        too, g(theta) is compensated (0 for the horizontal wafer handler).
    gains : Gains
        PD gains per motor.
    dob : DisturbanceObserver, optional
        Disturbance observer; None for none.
    torque_limit : float or array_like of shape (n,), optional
        Saturation level per motor (N m), > 0; None for no limit.

    Examples
    --------
    One tick on a unit-mass model: 10 mrad of error on motor 1 asks for more than the 5 N m limit.

    >>> import numpy as np
    >>> class UnitMass:
    ...     def mass_matrix(self, theta):
    ...         return np.eye(len(theta))
    ...     def bias(self, theta, dtheta):
    ...         return np.zeros(len(theta))
    >>> controller = MotionController(UnitMass(), Gains.from_bandwidth(2 * np.pi * 8), torque_limit=5.0)
    >>> state = controller.reset(np.zeros(2))
    >>> zero = np.zeros(2)
    >>> out = controller.step(state, zero, zero, np.array([0.01, 0.0]), zero, zero)
    >>> out.tau.tolist(), out.saturated.tolist(), bool(np.allclose(state.v_prev, out.v))
    ([5.0, 0.0], [True, False], True)
    """

    dynamics: Dynamics
    gains: Gains
    dob: DisturbanceObserver | None = None
    torque_limit: ArrayLike | None = None

    def __post_init__(self) -> None:
        if self.torque_limit is not None:
            limit = check_param("MotionController", "torque_limit", self.torque_limit, "N m")
            object.__setattr__(self, "torque_limit", limit)

    def reset(self, velocity0: ArrayLike) -> MotionState:
        """Fresh state for a constant feedback velocity ``velocity0`` (rad/s, one per motor;
        zeros at rest): v_prev = 0 and d_hat starting at 0."""
        velocity0 = np.atleast_1d(np.asarray(velocity0, dtype=float))
        dob = None if self.dob is None else self.dob.reset(velocity0)
        return MotionState(np.zeros_like(velocity0), dob)

    def step(
        self,
        state: MotionState,
        theta: np.ndarray,
        dtheta_s: np.ndarray,
        theta_r: np.ndarray,
        dtheta_r: np.ndarray,
        ddtheta_r: np.ndarray,
    ) -> MotionOutput:
        """Torques for one tick; arrays of shape (n,).

        Parameters
        ----------
        state : MotionState
            Advanced in place (v_prev, disturbance observer).
        theta, dtheta_s : ndarray
            Encoder angle (rad) and feedback velocity (rad/s).
        theta_r, dtheta_r, ddtheta_r : ndarray
            Reference angle (rad), velocity (rad/s) and acceleration (rad/s²).
        """
        gains = self.gains
        v = ddtheta_r + gains.kp * (theta_r - theta) + gains.kd * (dtheta_r - dtheta_s)
        if self.dob is None:
            d_hat = np.zeros_like(v)
        else:
            d_hat = self.dob.step(state.dob, dtheta_s, state.v_prev)
            v = v - d_hat
        mass = self.dynamics.mass_matrix(theta)
        bias = self.dynamics.bias(theta, dtheta_s)
        gravity = getattr(self.dynamics, "gravity", None)
        if gravity is not None:
            bias = bias + gravity(theta)
        tau = mass @ v + bias
        limit = self.torque_limit
        saturated = np.zeros(v.shape, dtype=bool) if limit is None else np.abs(tau) > limit
        if saturated.any():
            tau = np.clip(tau, -limit, limit)
            v = np.linalg.solve(mass, tau - bias)
        state.v_prev = v
        return MotionOutput(tau, v, d_hat, saturated)

    def run(
        self,
        theta: ArrayLike,
        dtheta_s: ArrayLike,
        theta_r: ArrayLike,
        dtheta_r: ArrayLike,
        ddtheta_r: ArrayLike,
        state: MotionState | None = None,
    ) -> MotionOutput:
        """Replay logged arrays (N, n) through ``step``; ``state`` defaults to
        ``reset(dtheta_s[0])``."""
        series = [np.asarray(s, dtype=float) for s in (theta, dtheta_s, theta_r, dtheta_r, ddtheta_r)]
        state = self.reset(series[1][0]) if state is None else state
        return replay(self.step, state, series)
