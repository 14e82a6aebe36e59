"""Input shapers against a flexible mode (docs/throughput.md): ZV, ZVD and EI.

A shaper is a short train of impulses, amplitudes Aᵢ ≥ 0 summing to 1 at times tᵢ ≥ 0, convolved
with a reference: a mode of natural frequency ω and damping ζ that the unshaped reference leaves
ringing with amplitude 1 rings, after the shaped one, with

    V(ω, ζ) = exp(−ζ ω t_n) · |Σᵢ Aᵢ exp(ζ ω tᵢ) exp(j ω √(1−ζ²) tᵢ)|

(Singer and Seering, 1990), the *residual vibration ratio*. With K = exp(−ζπ/√(1−ζ²)) and the
damped period T_d = 2π / (ω √(1−ζ²)):

- ZV: A = (1, K)/(1+K) at (0, T_d/2); V = 0 at the design mode only.
- ZVD: A = (1, 2K, K²)/(1+K)² at (0, T_d/2, T_d); also dV/dω = 0 there, so it tolerates a mode
  off by about ±14 % within V ≤ 5 %.
- EI (extra insensitive, Singhose, Seering and Singer): V equals a tolerated level V_tol at the
  design mode with dV/dω = 0, so V ≤ V_tol over about ±20 % at V_tol = 5 %. Undamped:
  A = ((1+V)/4, (1−V)/2, (1+V)/4) at (0, T_d/2, T_d); damped, Singhose's curve fits in ζ and V.

A shaped move lasts the base move plus t_n; its peak acceleration is never above the base move's
(a convex combination of shifted copies), so shaping keeps a move below the slip limit it was below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ddrobot.errors import InputError

__all__ = ["SHAPERS", "Shaper", "design", "residual_vibration"]

SHAPERS = ("none", "zv", "zvd", "ei")


@dataclass(frozen=True)
class Shaper:
    """Impulse amplitudes (sum 1) and times (s, the first 0) of an input shaper."""

    amplitudes: tuple[float, ...]
    times: tuple[float, ...]

    @property
    def duration(self) -> float:
        """The time of the last impulse, s: what shaping adds to a move."""
        return float(self.times[-1])


def design(kind: str, frequency_hz: float, damping: float = 0.0, vibration: float = 0.05) -> Shaper:
    """The shaper ``kind`` (zv, zvd, ei; none = a single unit impulse) for a mode at ``frequency_hz``.

    Parameters
    ----------
    kind : str
        One of :data:`SHAPERS`.
    frequency_hz : float
        The mode's natural frequency, Hz (> 0).
    damping : float
        Its damping ratio ζ, 0 ≤ ζ < 1 (EI's fit holds for ζ ≤ 0.3).
    vibration : float
        EI's tolerated residual vibration ratio V_tol, 0 < V < 1.
    """
    if kind not in SHAPERS:
        raise InputError(f"trajectory.shaper: {kind!r} is not allowed; use one of {', '.join(SHAPERS)}")
    if kind == "none":
        return Shaper((1.0,), (0.0,))
    if not (math.isfinite(frequency_hz) and frequency_hz > 0):
        raise InputError(f"trajectory.shaper_hz: {frequency_hz!r} is not allowed; > 0 Hz")
    if not (math.isfinite(damping) and 0 <= damping < 1):
        raise InputError(f"trajectory.shaper_damping: {damping!r} is not allowed; ≥ 0 and < 1")
    if not (math.isfinite(vibration) and 0 < vibration < 1):
        raise InputError(f"trajectory.shaper_vibration: {vibration!r} is not allowed; > 0 and < 1")
    root = math.sqrt(1.0 - damping**2)
    period = 1.0 / (frequency_hz * root)  # T_d, s
    k = math.exp(-damping * math.pi / root)
    if kind == "zv":
        return Shaper((1 / (1 + k), k / (1 + k)), (0.0, period / 2))
    if kind == "zvd":
        d = (1 + k) ** 2
        return Shaper((1 / d, 2 * k / d, k * k / d), (0.0, period / 2, period))
    v, z = vibration, damping  # EI, Singhose's fits (exact at ζ = 0)
    a1 = 0.24968 + 0.24962 * v + 0.80008 * z + 1.23328 * v * z + 0.49599 * z**2 + 3.17316 * v * z**2
    a3 = 0.25149 + 0.21474 * v - 0.83249 * z + 1.41498 * v * z + 0.85181 * z**2 - 4.90094 * v * z**2
    t2 = (0.49990 + 0.46159 * v * z + 4.26169 * v * z**2 + 1.75601 * v * z**3 + 8.57843 * v**2 * z
          - 108.644 * v**2 * z**2 + 336.989 * v**2 * z**3)  # fmt: skip
    if z == 0:
        a1, a3, t2 = (1 + v) / 4, (1 + v) / 4, 0.5
    return Shaper((a1, 1.0 - a1 - a3, a3), (0.0, t2 * period, period))


def residual_vibration(shaper: Shaper, frequency_hz: np.ndarray | float, damping: float = 0.0) -> np.ndarray:
    """V(ω, ζ) of the module docstring: the residual vibration left by ``shaper`` on a mode at
    ``frequency_hz`` (Hz) with damping ``damping``, relative to the unshaped reference (1)."""
    w = 2 * np.pi * np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    a, t = np.asarray(shaper.amplitudes), np.asarray(shaper.times)
    wd = w * math.sqrt(1.0 - damping**2)
    terms = a[None, :] * np.exp(damping * w[:, None] * (t[None, :] - t[-1]))
    vector = np.sum(terms * np.exp(1j * wd[:, None] * t[None, :]), axis=1)
    return np.abs(vector)
