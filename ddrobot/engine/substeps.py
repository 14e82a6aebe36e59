"""How many RK4 substeps per servo period a plant needs, from its fastest eigenvalues.

The plant is linearized at its initial state (at rest, springs relaxed, no torque): there the
tanh-smoothed Coulomb friction has its steepest slope, F_c / ω_s over the rotor inertia, which on
light rotors is the plant's fastest eigenvalue (UR5's wrist: λ ≈ −1.2e4 /s), faster than the
motor-side spring modes. With h = dt / substeps, classical RK4 is stable where its stability
function R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 has |R(hλ)| ≤ 1 for every eigenvalue λ.

``sim.substeps = "auto"`` (:func:`choose`) takes the fewest substeps with |hλ| ≤ :data:`REACH`
for every eigenvalue: inside the stability region with room to spare, where RK4's error on the
fastest mode is small enough that the wafer or tool path stays within 1e-8 m of ode:dop853 at
rtol 1e-10 (the bound ``ddrobot bench`` and the tests measure on every example robot). A fixed
number is checked (:func:`check`): one that makes a mode unstable is refused before the run,
naming the mode or the friction term and the substeps it needs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ddrobot.errors import InputError

__all__ = ["REACH", "Choice", "check", "choose", "eigenvalues", "rk4_gain"]

REACH = 0.9  # max |h λ| that "auto" allows (RK4 is stable to |hλ| = 2.78 on the real axis)
MAX_AUTO = 1000  # the most substeps "auto" picks (ddrobot.ranges.MAX_SUBSTEPS)


def rk4_gain(z: np.ndarray) -> np.ndarray:
    """|R(z)| of classical RK4 at z = h λ."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def _unstable(z: np.ndarray) -> np.ndarray:
    """Where RK4 grows faster than the exact solution, beyond decay: |R(z)| > max(1, |e^z|)
    (a physically unstable mode, Re λ > 0, is the plant's, not the integrator's)."""
    return rk4_gain(z) > np.maximum(1.0, np.exp(np.minimum(z.real, 700.0))) * (1 + 1e-9)


def eigenvalues(rhs: Callable[[np.ndarray], np.ndarray], y0: np.ndarray) -> np.ndarray:
    """Eigenvalues (1/s) of ∂rhs/∂y at y0, by central differences of ``rhs`` (step 1e-7 per state,
    well below the friction's smoothing velocity)."""
    n = len(y0)
    jac = np.empty((n, n))
    for j in range(n):
        step = np.zeros(n)
        step[j] = 1e-7
        jac[:, j] = (rhs(y0 + step) - rhs(y0 - step)) / 2e-7
    return np.linalg.eigvals(jac)


@dataclass(frozen=True)
class Choice:
    """The substeps of a run and why: the fastest eigenvalue (1/s) and its |h λ| at that count."""

    substeps: int
    fastest: complex
    reach: float
    rule: str  # "auto" or "fixed"

    def as_metrics(self) -> dict[str, object]:
        """The choice as plain data for metrics.json."""
        return {
            "substeps": self.substeps,
            "rule": self.rule,
            "fastest_eigenvalue_real_per_s": float(self.fastest.real),
            "fastest_eigenvalue_imag_per_s": float(self.fastest.imag),
            "h_lambda": float(self.reach),
        }


def _needed(lam: np.ndarray, dt: float, reach: float) -> int:
    fastest = float(np.max(np.abs(lam))) if len(lam) else 0.0
    return max(1, int(np.ceil(fastest * dt / reach - 1e-12)))


def choose(lam: np.ndarray, dt: float, what: Callable[[complex], str] | None = None) -> Choice:
    """The fewest substeps with |h λ| ≤ REACH for every eigenvalue ``lam`` (1/s), period ``dt``
    (s); more than MAX_AUTO is an InputError naming the eigenvalue (``what`` describes it)."""
    s = _needed(lam, dt, REACH)
    if s > MAX_AUTO:
        worst = complex(lam[np.argmax(np.abs(lam))])
        raise InputError(
            f"sim.substeps: the plant's fastest eigenvalue, {_describe(worst, what)}, needs "
            f"{s} RK4 substeps per period, more than {MAX_AUTO}; check the rotor inertias and friction"
        )
    fastest = complex(lam[np.argmax(np.abs(lam))]) if len(lam) else 0j
    return Choice(s, fastest, abs(fastest) * dt / s, "auto")


def _describe(lam: complex, what: Callable[[complex], str] | None = None) -> str:
    if what is not None:
        return what(lam)
    if abs(lam.imag) > 1e-9 * abs(lam):
        wn = abs(lam)
        return f"a mode at {wn / (2 * np.pi):.4g} Hz (damping {-lam.real / wn:.3g})"
    return f"a real eigenvalue of {lam.real:.4g} /s"


def check(lam: np.ndarray, dt: float, substeps: int, what: Callable[[complex], str] | None = None) -> Choice:
    """The fixed ``substeps`` if RK4 is stable on every eigenvalue at it, else InputError naming
    the fastest unstable one (``what`` describes an eigenvalue: a mode, a friction term) and the
    substeps it needs."""
    h = dt / substeps
    unstable = _unstable(h * lam)
    if np.any(unstable):
        bad = lam[unstable]
        worst = complex(bad[np.argmax(np.abs(bad))])
        stable = substeps
        while np.any(_unstable((dt / stable) * lam)):
            stable += 1
        raise InputError(
            f"sim.substeps: {substeps} is not allowed for this plant; RK4 at {substeps} substeps is unstable "
            f"on {_describe(worst, what)}: it needs at least {stable} "
            f'("auto" picks {_needed(lam, dt, REACH)})'
        )
    fastest = complex(lam[np.argmax(np.abs(lam))]) if len(lam) else 0j
    return Choice(substeps, fastest, abs(fastest) * h, "fixed")
