"""State observer of the unit-inertia rigid-body dynamics, eq. (10) of the paper."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ._common import second_order
from .discretize import DiscreteSystem, LTIState, bilinear

__all__ = ["ObserverOutput", "StateObserver"]


class ObserverOutput(NamedTuple):
    """Observed state per motor: ``angle`` x1 (rad) and ``velocity`` x2 (rad/s)."""

    angle: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True, eq=False)
class StateObserver:
    """Per-motor observer of a double integrator driven by v and corrected by the encoder angle.

    Eq. (10), for each motor::

        x1' = -2 zo wo x1 + x2 + 2 zo wo theta
        x2' = -wo² x1 + wo² theta + v

    discretized by the bilinear transform. Inputs are the measured angle theta (rad) and the
    commanded unit-inertia acceleration v (rad/s²) of the previous tick (v of the current tick
    would close an algebraic loop through the motion controller).

    Parameters
    ----------
    omega : float or array_like of shape (n,)
        Observer natural frequency wo (rad/s), > 0 and below the Nyquist frequency pi / dt.
    zeta : float or array_like of shape (n,)
        Observer damping ratio zo, > 0.
    dt : float
        Sampling period (s).

    Examples
    --------
    The observed velocity x2 of an encoder angle ramping at 0.3 rad/s (no commanded acceleration):

    >>> import numpy as np
    >>> observer = StateObserver(omega=2 * np.pi * 40, zeta=0.7, dt=5e-4)
    >>> t = np.arange(2000)[:, None] * 5e-4
    >>> out = observer.run(1.0 + 0.3 * t, np.zeros_like(t))
    >>> bool(np.allclose(out.angle[-1], 1.0 + 0.3 * t[-1])), round(float(out.velocity[-1, 0]), 6)
    (True, 0.3)
    """

    omega: ArrayLike
    zeta: ArrayLike
    dt: float
    discrete: DiscreteSystem = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dt, wo, zo = second_order(self)
        one, zero = np.ones_like(wo), np.zeros_like(wo)
        A = np.stack((np.stack((-2 * zo * wo, one), -1), np.stack((-(wo**2), zero), -1)), 1)
        B = np.stack((np.stack((2 * zo * wo, zero), -1), np.stack((wo**2, one), -1)), 1)
        system = bilinear(A, B, np.eye(2), np.zeros((2, 2)), dt)
        object.__setattr__(self, "discrete", system)

    def reset(self, theta0: ArrayLike) -> LTIState:
        """Fresh state with x1 = ``theta0`` (rad, one per motor) and x2 = 0."""
        return self.discrete.equilibrium(theta0, 0.0)

    def step(self, state: LTIState, theta: np.ndarray, v: np.ndarray) -> ObserverOutput:
        """Advance one tick with encoder angle ``theta`` (rad) and previous-tick ``v`` (rad/s²)."""
        y = self.discrete.step(state, theta, v)
        return ObserverOutput(y[:, 0], y[:, 1])

    def run(self, theta: ArrayLike, v: ArrayLike, state: LTIState | None = None) -> ObserverOutput:
        """Observe logged ``theta`` and previous-tick ``v`` (N, n); ``state`` defaults to
        ``reset(theta[0])``."""
        theta = np.asarray(theta, dtype=float)
        y = self.discrete.run(self.reset(theta[0]) if state is None else state, theta, v)
        return ObserverOutput(y[..., 0], y[..., 1])
