"""Velocity filters: the corrector low-pass filter (eq. 11), a notch filter and the derivative.

Each filter is an immutable parameter object holding its :class:`~controllers.DiscreteSystem`
(``.discrete``); the evolving state is a separate :class:`~controllers.LTIState` from ``reset``.
Parameters are scalars (shared by all motors) or one value per motor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._common import check_param, check_period, per_channel, second_order
from .discretize import DiscreteSystem, LTIState, bilinear_tf

__all__ = ["LowPassFilter", "NotchFilter", "NumericalDerivative"]


class _SignalFilter:
    """Single-input single-output per-motor filter built on ``self.discrete``."""

    discrete: DiscreteSystem

    def reset(self, initial: ArrayLike = 0.0) -> LTIState:
        """Fresh state at rest under a constant input ``initial`` (scalar or one per motor).

        The default 0 is the zero state; pass ``np.zeros(n)`` to size n channels explicitly.
        """
        return self.discrete.equilibrium(initial)

    def step(self, state: LTIState, u: np.ndarray) -> np.ndarray:
        """Filter one sample ``u`` (shape (n,)); advances ``state`` and returns shape (n,)."""
        return self.discrete.step(state, u)[:, 0]

    def run(self, u: ArrayLike, state: LTIState | None = None) -> np.ndarray:
        """Filter a logged signal of shape (N, n); ``state`` defaults to ``reset(u[0])``."""
        u = np.asarray(u, dtype=float)
        return self.discrete.run(self.reset(u[0]) if state is None else state, u)[..., 0]


@dataclass(frozen=True, eq=False)
class LowPassFilter(_SignalFilter):
    """Corrector low-pass filter, eq. (11): ``F(s) = wc² / (s² + 2 zc wc s + wc²)``.

    Unity DC gain; discretized by the bilinear transform (plain, as in the paper, or pre-warped
    at ``omega`` so gain and phase at the cut-off are exact). Starts from rest.

    Parameters
    ----------
    omega : float or array_like of shape (n,)
        Cut-off (natural) frequency wc (rad/s), > 0 and below the Nyquist frequency pi / dt.
    zeta : float or array_like of shape (n,)
        Damping ratio zc of the poles, > 0.
    dt : float
        Sampling period (s).
    prewarp : bool
        Pre-warp the bilinear transform at ``omega``.

    Examples
    --------
    A 20 Hz filter sampled at 2 kHz follows a unit step with unity DC gain:

    >>> import numpy as np
    >>> lowpass = LowPassFilter(omega=2 * np.pi * 20, zeta=0.7, dt=5e-4)
    >>> u = np.zeros((2000, 1))
    >>> u[10:] = 1.0
    >>> y = lowpass.run(u)
    >>> y.shape, float(y[9, 0]), round(float(y[-1, 0]), 6)
    ((2000, 1), 0.0, 1.0)
    """

    omega: ArrayLike
    zeta: ArrayLike
    dt: float
    prewarp: bool = False
    discrete: DiscreteSystem = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dt, wc, zc = second_order(self)
        den = np.stack((np.ones_like(wc), 2.0 * zc * wc, wc**2), axis=1)
        system = bilinear_tf(wc[:, None] ** 2, den, dt, prewarp=wc if self.prewarp else None)
        object.__setattr__(self, "discrete", system)


@dataclass(frozen=True, eq=False)
class NotchFilter(_SignalFilter):
    """Band-reject filter ``N(s) = (s² + wn²) / (s² + w s + wn²)``.

    Zero gain at the centre ``wn``, unity gain at DC and at high frequency, -3 dB at the edges of a
    band of width ``w`` around ``wn``. Pre-warped at ``wn`` by default so the notch sits exactly
    at its centre frequency after the bilinear transform.

    Parameters
    ----------
    center : float or array_like of shape (n,)
        Centre frequency wn (rad/s), > 0 and below the Nyquist frequency pi / dt.
    width : float or array_like of shape (n,)
        -3 dB bandwidth w (rad/s), > 0 (quality factor wn / w).
    dt : float
        Sampling period (s).
    prewarp : bool
        Pre-warp the bilinear transform at ``center``.
    """

    center: ArrayLike
    width: ArrayLike
    dt: float
    prewarp: bool = True
    discrete: DiscreteSystem = field(init=False, repr=False)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        dt = check_period(owner, self.dt)
        center = check_param(owner, "center", self.center, "rad/s", below=np.pi / dt)
        width = check_param(owner, "width", self.width, "rad/s")
        wn, w = per_channel(owner, center=center, width=width)
        num = np.stack((np.ones_like(wn), np.zeros_like(wn), wn**2), axis=1)
        den = np.stack((np.ones_like(wn), w, wn**2), axis=1)
        system = bilinear_tf(num, den, dt, prewarp=wn if self.prewarp else None)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "discrete", system)


@dataclass(frozen=True, eq=False)
class NumericalDerivative(_SignalFilter):
    """Backward difference ``(theta[k] - theta[k-1]) / dt``: the raw velocity (rad/s).

    ``reset(theta0)`` sets the previous sample to ``theta0`` (rad), so the first output is 0 when
    the first reading equals it.

    Parameters
    ----------
    dt : float
        Sampling period (s).
    """

    dt: float
    discrete: DiscreteSystem = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dt = check_period(type(self).__name__, self.dt)
        system = DiscreteSystem([[0.0]], [[1.0]], [[-1.0 / dt]], [[1.0 / dt]], dt)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "discrete", system)
