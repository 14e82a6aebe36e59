"""The flexible mode from a log: the frequency response torque → encoder and its two-inertia fit
(docs/identification.md).

The two-inertia drive of one motor: rotor J_r (read by the encoder, driven by τ) on a spring K
with damper c to a load J_l, viscous friction b on the rotor:

    J_r θ̈_r = τ − b θ̇_r − K (θ_r − θ_l) − c (θ̇_r − θ̇_l),    J_l θ̈_l = K (θ_r − θ_l) + c (θ̇_r − θ̇_l)

Anti-resonance ω_a = √(K / J_l) (the locked-rotor mode, damping ζ_a = c / (2 ω_a J_l)), resonance
ω_r = ω_a √((J_r + J_l) / J_r). The fit compares the *sampled* model (torque held over a servo
period, encoder read at the ticks: the exact zero-order-hold discretization) with the measured
response, so the half-sample lag of the hold does not bias the frequencies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

__all__ = ["ModeFit", "fit_two_inertia", "frequency_response", "two_inertia_response"]


def two_inertia_response(
    f_hz: np.ndarray,
    j_total: float,
    f_a: float,
    zeta_a: float,
    f_r: float,
    dt: float | None,
    viscous: float = 0.0,
) -> np.ndarray:
    """θ_r / τ (rad/(N m)) of the two-inertia drive at ``f_hz``: continuous (``dt`` None) or
    sampled with a zero-order hold of period ``dt`` (s)."""
    wa, wr = 2 * np.pi * f_a, 2 * np.pi * f_r
    j_r = j_total * (wa / wr) ** 2
    j_l = j_total - j_r
    k, c = wa**2 * j_l, 2 * zeta_a * wa * j_l
    a = np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [-k / j_r, k / j_r, -(c + viscous) / j_r, c / j_r],
            [k / j_l, -k / j_l, c / j_l, -c / j_l],
        ]
    )
    b = np.array([0.0, 0.0, 1.0 / j_r, 0.0])
    cvec = np.array([1.0, 0.0, 0.0, 0.0])
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    if dt is None:
        return np.array([cvec @ np.linalg.solve(si * np.eye(4) - a, b) for si in s])
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4] = a * dt, b * dt
    e = scipy.linalg.expm(m)
    ad, bd = e[:4, :4], e[:4, 4]
    z = np.exp(s * dt)
    return np.array([cvec @ np.linalg.solve(zi * np.eye(4) - ad, bd) for zi in z])


def frequency_response(
    u: np.ndarray, y: np.ndarray, fs: float, period_samples: int, r: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies (Hz), the response y/u and the coherence of u and y, from whole periods of a
    periodic excitation (scipy.signal.csd/welch, one boxcar window per period: no leakage).

    With the reference ``r`` (the excitation, uncorrelated with the loop's noise) the response is
    S_ry / S_ru, which stays unbiased in closed loop; without it S_uy / S_uu (H1).
    """
    opts = {"fs": fs, "window": "boxcar", "nperseg": period_samples, "noverlap": 0, "detrend": "constant"}
    f, suy = scipy.signal.csd(u, y, **opts)
    _, suu = scipy.signal.welch(u, **opts)
    _, syy = scipy.signal.welch(y, **opts)
    if r is not None:
        _, sry = scipy.signal.csd(r, y, **opts)
        _, sru = scipy.signal.csd(r, u, **opts)
        g = sry / sru
    else:
        g = suy / suu
    coh = np.abs(suy) ** 2 / (suu * syy)
    return f, g, coh


@dataclass(frozen=True)
class ModeFit:
    """The two-inertia fit of one motor: frequencies in Hz, inertias in kg m², K in N m/rad."""

    anti_resonance_hz: float
    resonance_hz: float
    damping: float  # ζ of the anti-resonance (the locked-rotor mode)
    rotor_inertia: float
    load_inertia: float
    stiffness: float
    residual: float  # RMS of |log(G_model / G_measured)| over the fitted lines
    coherence: float  # mean coherence over the fitted lines


def fit_two_inertia(
    f: np.ndarray, g: np.ndarray, coh: np.ndarray, dt: float | None, j_total: float, viscous: float = 0.0
) -> ModeFit:
    """Least squares on log(G_model / G_measured) (magnitude and phase), weighted by the coherence;
    ``j_total`` (kg m²) the rigid inertia, a starting value (the fit frees it)."""
    keep = (f > 0) & np.isfinite(g) & (np.abs(g) > 0)
    f, g, coh = f[keep], g[keep], np.clip(coh[keep], 0.0, 1.0)
    mag = np.abs(g) * (2 * np.pi * f) ** 2 * j_total  # 1 where the drive moves as one body
    i_a = int(np.argmin(mag))
    above = f > f[i_a]
    f_a0 = f[i_a]
    f_r0 = f[above][int(np.argmax(mag[above]))] if np.any(above) else 4 * f_a0
    w = np.sqrt(coh) + 1e-3

    def model(x: np.ndarray) -> np.ndarray:
        jt, fa, za, fr = np.exp(x)
        return two_inertia_response(f, jt, fa, za, fa + fr, dt, viscous)

    def resid(x: np.ndarray) -> np.ndarray:
        e = np.log(model(x) / g)
        return np.concatenate([w * e.real, w * np.angle(np.exp(1j * e.imag))])

    best = None
    for za0 in (0.02, 0.1):
        x0 = np.log([j_total, f_a0, za0, max(f_r0 - f_a0, 0.1 * f_a0)])
        res = scipy.optimize.least_squares(resid, x0, method="lm", max_nfev=4000)
        if best is None or res.cost < best.cost:
            best = res
    jt, fa, za, dfr = np.exp(best.x)
    fr = fa + dfr
    wa, wr = 2 * np.pi * fa, 2 * np.pi * fr
    j_r = jt * (wa / wr) ** 2
    j_l = jt - j_r
    e = np.log(model(best.x) / g)
    return ModeFit(
        float(fa),
        float(fr),
        float(za),
        float(j_r),
        float(j_l),
        float(wa**2 * j_l),
        float(np.sqrt(np.mean(np.abs(e) ** 2))),
        float(np.mean(coh)),
    )
