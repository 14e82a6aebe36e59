"""Classical stability margins of a sampled loop response L(e^{jωT}).

The method is python-control's for frequency-response data (``control.stability_margins`` of a
smoothed ``control.frd``, ``returnall=True``): an interpolating parametric cubic spline through
(Re L, Im L) over ω (``scipy.interpolate.splprep``, weights 1 / (|L| + 0.001), s = 0), the phase
and gain crossovers between samples by Brent's method, the local minima of |1 + L| by Brent's
minimization. It is reimplemented here for one reason, speed: python-control evaluates the spline
a frequency at a time in a Python loop (about 90 ms per loop response of 600 points, two thirds of
a tuning trial's linear check); this evaluates it over all frequencies in one ``splev`` call, the
same arithmetic. ``tests/test_margins.py`` checks the results equal python-control's.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.interpolate import splev, splprep
from scipy.optimize import brentq, minimize_scalar

__all__ = ["FrdMargins", "frd_margins"]


class FrdMargins(NamedTuple):
    """Every crossing of a loop response (arrays, one entry per crossing or local minimum).

    Attributes
    ----------
    gain : gain margins (linear, 1 / |L|) at the phase crossovers ``w_180``
    phase_deg : phase margins (degrees) at the gain crossovers ``w_c``
    stability : local minima of |1 + L| at ``w_stab``
    w_180, w_c, w_stab : rad/s
    """

    gain: np.ndarray
    phase_deg: np.ndarray
    stability: np.ndarray
    w_180: np.ndarray
    w_c: np.ndarray
    w_stab: np.ndarray


def frd_margins(response: np.ndarray, omega: np.ndarray) -> FrdMargins:
    """All gain, phase and stability margins of the loop response ``response`` (complex, sampled
    at increasing ``omega``, rad/s), as ``control.stability_margins(control.frd(response, omega,
    dt), returnall=True)`` returns them."""
    response, omega = np.asarray(response, dtype=complex), np.asarray(omega, dtype=float)
    if omega.size < 2 or np.any(np.diff(omega) <= 0):
        raise ValueError("frd_margins: omega must hold two or more increasing frequencies")
    degree = 3 if omega.size > 3 else omega.size - 1
    spline, _ = splprep(u=omega, x=[response.real, response.imag], w=1.0 / (np.abs(response) + 0.001),
                        s=0.0, k=degree)  # fmt: skip

    def loop(w: np.ndarray | float) -> np.ndarray | complex:
        if np.ndim(w) and not np.size(w):  # no crossing: FITPACK refuses an empty array
            return np.empty(0, dtype=complex)
        re, im = splev(w, spline, der=0)
        return re + 1j * im if np.ndim(w) else complex(re + 1j * im)

    def gain_minus_one(w: float) -> float:
        return float(np.abs(loop(w)) - 1)

    def angle_from_minus_180(w: float) -> float:
        return float(np.angle(-loop(w)))

    def distance_from_minus_one(w: float) -> float:
        return float(np.abs(loop(w) + 1.0))

    sampled = loop(omega)
    cross = np.where(np.diff(np.sign(np.angle(-sampled))))[0]
    cross = cross[np.real(loop(omega[cross])) <= 0]
    w_180 = np.array([brentq(angle_from_minus_180, omega[i], omega[i + 1]) for i in cross])
    cross = np.where(np.diff(np.sign(np.abs(sampled) - 1)))[0]
    w_c = np.array([brentq(gain_minus_one, omega[i], omega[i + 1]) for i in cross])
    (minima,) = np.where(np.diff(np.sign(np.diff(np.abs(sampled + 1.0)))) > 0)
    w_stab = np.array(
        [minimize_scalar(distance_from_minus_one, bracket=(omega[i], omega[i + 1])).x for i in minima]
    )
    w_stab = w_stab[(w_stab >= omega[0]) * (w_stab <= omega[-1])]
    with np.errstate(all="ignore"):  # |L| = 0 gives an infinite gain margin
        gain = 1.0 / np.abs(loop(w_180))
    phase = np.remainder(np.angle(loop(w_c), deg=True), 360.0) - 180.0
    return FrdMargins(gain, phase, np.abs(loop(w_stab) + 1.0), w_180, w_c, w_stab)
