"""Disturbance observer: the lumped disturbance d in theta'' = v + d, per motor."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._common import check_nyquist, check_param, check_period
from .discretize import DiscreteSystem, LTIState, bilinear

__all__ = ["DisturbanceObserver"]


@dataclass(frozen=True, eq=False)
class DisturbanceObserver:
    """First-order disturbance observer, used in place of an integrator in the motion controller.

    Loop-free form (no algebraic loop with the control law)::

        d_hat = wq (dtheta_s - z),    z' = v_prev + d_hat

    i.e. ``d_hat = Q(s) (s dtheta_s - v_prev)`` with ``Q(s) = wq / (s + wq)``, discretized by the
    bilinear transform as a 1-state system with inputs [dtheta_s, v_prev] and output d_hat.
    ``2 zc wc`` of the corrector filter is no stability bound: with the filtered velocity fed back
    (the conventional loop), PD 8 Hz and a 20 Hz filter (2 zc wc = 28 Hz), the linearized loop is
    already unstable from a bandwidth of about 4.9 Hz (a 15.5 Hz mode). Check the closed-loop poles
    (``ddrobot analyze``) for the gains and filter in use.

    Parameters
    ----------
    bandwidth : float or array_like of shape (n,)
        Q-filter bandwidth wq (rad/s), >= 0 and below the Nyquist frequency pi / dt; 0 disables the
        observer (d_hat is exactly 0).
    dt : float
        Sampling period (s).

    Examples
    --------
    A velocity growing at 2 rad/s² that the controller did not command (v = 0) is a constant
    disturbance of 2 rad/s²; a 5 Hz observer finds it:

    >>> import numpy as np
    >>> dob = DisturbanceObserver(bandwidth=2 * np.pi * 5, dt=5e-4)
    >>> t = np.arange(4000)[:, None] * 5e-4
    >>> d_hat = dob.run(2.0 * t, np.zeros_like(t))
    >>> round(float(d_hat[0, 0]), 6), round(float(d_hat[-1, 0]), 6)
    (0.0, 2.0)
    """

    bandwidth: ArrayLike
    dt: float
    discrete: DiscreteSystem = field(init=False, repr=False)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        dt = check_period(owner, self.dt)
        bandwidth = check_param(owner, "bandwidth", self.bandwidth, "rad/s", allow_zero=True)
        check_nyquist(owner, "bandwidth", bandwidth, dt)
        wq = np.atleast_1d(bandwidth)[:, None, None]
        one = np.ones_like(wq)
        A, C = -wq, -wq
        B = np.concatenate((wq, one), axis=2)
        D = np.concatenate((wq, 0 * one), axis=2)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "bandwidth", bandwidth)
        object.__setattr__(self, "discrete", bilinear(A, B, C, D, dt))

    def reset(self, velocity0: ArrayLike = 0.0) -> LTIState:
        """Fresh state giving d_hat = 0 for a constant feedback velocity ``velocity0`` (rad/s)."""
        return self.discrete.equilibrium(velocity0, 0.0)

    def step(self, state: LTIState, velocity: np.ndarray, v_prev: np.ndarray) -> np.ndarray:
        """Estimate d (rad/s², shape (n,)) from the feedback velocity (rad/s) and previous v."""
        return self.discrete.step(state, velocity, v_prev)[:, 0]

    def run(self, velocity: ArrayLike, v_prev: ArrayLike, state: LTIState | None = None) -> np.ndarray:
        """Estimate d from logged arrays (N, n); ``state`` defaults to ``reset(velocity[0])``."""
        velocity = np.asarray(velocity, dtype=float)
        state = self.reset(velocity[0]) if state is None else state
        return self.discrete.run(state, velocity, v_prev)[..., 0]
