"""Disk margins of a sampled loop, loop-at-a-time and multiloop (issue 31).

A disk margin (Blight, Dailey and Gangsaas 1994; Seiler, Packard and Gahinet, "An introduction to
disk margins", IEEE Control Systems Magazine 40(5), 2020) is the largest α such that the loop
stays stable for every complex gain perturbation f in the disk

    D(α, σ) = { (1 + (1 − σ) δ / 2) / (1 − (1 + σ) δ / 2) : |δ| < α }

inserted in the loop; it bounds simultaneous gain *and* phase changes, where the classical margins
take one at a time. For a stable nominal loop L (negative feedback, S = (I + L)⁻¹, T = L S):

    α(ω) = 1 / μ_Δ( S(e^{jωT}) + (σ − 1) / 2 · I ),        α = min_ω α(ω)

with μ_Δ the structured singular value over the perturbation structure Δ. This module uses the
balanced skew σ = 0, where S + (σ − 1)/2·I = S − I/2 = (S − T)/2 (since S + T = I):

- **loop-at-a-time** (one loop perturbed, the others closed and nominal): Δ is one complex scalar,
  μ = |S_i − 1/2| with S_i = 1 / (1 + L_i) of the loop broken at motor i, the others closed (the
  i-th diagonal entry of the multiloop S);
- **multiloop** (every loop perturbed at once, independently): Δ = diag(δ_1, ..., δ_n), complex;
  μ is bounded above by the D-scaled singular value inf_D σ̄(D M D⁻¹), D > 0 diagonal, which is
  the bound python-control's ``disk_margins`` takes (SLICOT ``ab13md``) and is exact for n ≤ 3
  (Doyle 1982). The multiloop α is therefore conservative (a lower bound of the true one) for
  n > 3 and never above a loop-at-a-time α (|M_ii| ≤ μ: perturbing one loop is a case of
  perturbing all).

The disk at σ = 0 is symmetric in decibels: α gives the gain interval
[(1 − α/2) / (1 + α/2), (1 + α/2) / (1 − α/2)] (upper ∞ for α ≥ 2) with the phase held, and the
phase interval ±2 atan(α/2) with the gain held. An unstable nominal loop has no disk margin
(α = 0, gain interval [1, 1], phase 0°).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import minimize

__all__ = ["disk_figures", "disk_margin_multiloop", "disk_margin_siso", "mu_upper_bound"]


def disk_figures(alpha: float, at_hz: float | None = None) -> dict[str, Any]:
    """The balanced (σ = 0) disk margin ``alpha`` as plain data.

    Returns ``alpha``, ``gain_lower`` and ``gain_upper`` (factors on the loop gain; the upper is
    None, i.e. ∞, for α ≥ 2), ``gain_lower_db`` and ``gain_upper_db`` (dB), ``phase_deg`` (the
    symmetric phase interval's half-width, degrees) and ``at_hz`` (the frequency of the smallest
    α(ω), Hz; None for an unstable loop).
    """
    a = float(max(alpha, 0.0))
    half = a / 2.0
    lower = (1.0 - half) / (1.0 + half) if half < 1.0 else 0.0
    upper = (1.0 + half) / (1.0 - half) if half < 1.0 else None
    return {
        "alpha": a,
        "gain_lower": lower,
        "gain_upper": upper,
        "gain_lower_db": float(20 * np.log10(lower)) if lower > 0 else None,
        "gain_upper_db": None if upper is None else float(20 * np.log10(upper)),
        "phase_deg": float(np.degrees(2.0 * np.arctan(half))),
        "at_hz": at_hz,
    }


def disk_margin_siso(response: np.ndarray, freqs_hz: np.ndarray) -> tuple[float, float]:
    """(α, frequency in Hz) of the balanced disk margin of a SISO loop response L(e^{jωT}) sampled
    at ``freqs_hz``: α = 1 / max_ω |1 / (1 + L) − 1/2| (the nominal loop must be stable)."""
    balanced = np.abs(1.0 / (1.0 + np.asarray(response)) - 0.5)
    k = int(np.argmax(balanced))
    return float(1.0 / balanced[k]), float(np.asarray(freqs_hz)[k])


def _two_by_two(m: np.ndarray) -> np.ndarray:
    """inf_D σ̄(D M D⁻¹) of a stack of 2 × 2 matrices (F, 2, 2) in closed form. D = diag(1, t)
    scales the off-diagonal entries to b/t and c t and keeps the determinant, and
    σ̄² = (‖M‖F² + √(‖M‖F⁴ − 4 |det M|²)) / 2 grows with the Frobenius norm, so the best t makes
    |b|/t = |c| t: ‖M‖F² = |a|² + |d|² + 2 |b| |c|."""
    frob = np.abs(m[:, 0, 0]) ** 2 + np.abs(m[:, 1, 1]) ** 2 + 2 * np.abs(m[:, 0, 1]) * np.abs(m[:, 1, 0])
    det = np.abs(m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0])
    return np.sqrt((frob + np.sqrt(np.maximum(frob**2 - 4 * det**2, 0.0))) / 2)


def _balanced(m: np.ndarray, sweeps: int = 8) -> np.ndarray:
    """Osborne-style diagonal balancing of a stack of matrices (F, n, n): σ̄(D M D⁻¹) of the
    balanced D, an upper bound of inf_D σ̄ at every frequency (cheap, vectorized; exact for n = 2,
    :func:`_two_by_two`)."""
    if m.shape[1] == 2:
        return _two_by_two(m)
    d = np.ones(m.shape[:2])
    off = ~np.eye(m.shape[1], dtype=bool)
    for _ in range(sweeps):
        scaled = d[:, :, None] * m / d[:, None, :]
        mag = np.abs(scaled) * off
        col, row = np.linalg.norm(mag, axis=1), np.linalg.norm(mag, axis=2)
        ok = (col > 0) & (row > 0)
        d = d * np.where(ok, np.sqrt(np.where(ok, col, 1.0) / np.where(ok, row, 1.0)), 1.0)
        d = d / d[:, :1]
    plain = np.linalg.svd(m, compute_uv=False)[:, 0]
    return np.minimum(np.linalg.svd(d[:, :, None] * m / d[:, None, :], compute_uv=False)[:, 0], plain)


def mu_upper_bound(m: np.ndarray) -> float:
    """inf over positive diagonal D of σ̄(D M D⁻¹) for one complex (n, n) matrix: the upper bound of
    μ over diagonal complex scalar perturbations (exact for n ≤ 3), by minimizing over log D
    (a convex problem in log D) from the balanced start."""
    n = m.shape[0]
    if n <= 2:
        return float(abs(m[0, 0])) if n == 1 else float(_two_by_two(m[None])[0])

    def top(x: np.ndarray) -> float:
        d = np.exp(np.concatenate(([0.0], x)))
        return float(np.linalg.svd(d[:, None] * m / d[None, :], compute_uv=False)[0])

    start = np.zeros(n - 1)
    result = minimize(top, start, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12,
                                                                 "maxiter": 400 * n})  # fmt: skip
    return float(min(result.fun, top(start), _balanced(m[None])[0]))


def disk_margin_multiloop(sensitivity: np.ndarray, freqs_hz: np.ndarray) -> tuple[float, float]:
    """(α, frequency in Hz) of the balanced multiloop disk margin from the sampled multiloop
    sensitivity S(e^{jωT}) = (I + L)⁻¹, shape (F, n, n): α = 1 / max_ω μ̄(S − I/2), μ̄ the
    D-scaled upper bound (:func:`mu_upper_bound`).

    The maximum over frequency is found exactly without scaling every sample: the balanced bound
    (:func:`_balanced`) is computed everywhere, then the optimized bound at samples in decreasing
    order of it, until the balanced bound falls below the largest optimized value.
    """
    s = np.asarray(sensitivity, dtype=complex)
    m = s - 0.5 * np.eye(s.shape[1])[None]
    cheap = _balanced(m)
    best, where = -np.inf, 0
    for k in np.argsort(cheap)[::-1]:
        if cheap[k] <= best * (1.0 + 1e-9):
            break
        value = mu_upper_bound(m[k])
        if value > best:
            best, where = value, int(k)
    return float(1.0 / best), float(np.asarray(freqs_hz)[where])
