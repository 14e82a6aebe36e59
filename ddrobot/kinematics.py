"""Radial-arm kinematics of the belt-driven wafer handler (docs/model.md).

With motor angles θ = (θ1, θ2), β = (θ1 − θ2)/2 and arm direction Tθ = (θ1 + θ2)/2, the wafer
centre sits at radial position r = (L1 + L2)·cos β + L3 (for L1 = L2) along the direction Tθ.
The robot's branch is θ1 = Tθ + β, θ2 = Tθ − β with β ∈ (0, π). Angles are never wrapped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddrobot.errors import InputError

__all__ = ["MID_STROKE_RADIUS", "RadialArm", "polar_motion", "wafer_motion"]

MID_STROKE_RADIUS = 0.45  # m, mid-stroke of the paper's 0.2 → 0.7 m move (where modes are set)


@dataclass(frozen=True)
class RadialArm:
    """Geometry of the radial arm: link lengths L1, L2 and wrist-to-wafer L3, m."""

    l1: float
    l2: float
    l3: float

    def __post_init__(self) -> None:
        if not np.isclose(self.l1, self.l2, rtol=1e-9):
            raise InputError(
                f"robot: radial kinematics need equal link lengths, got L1={self.l1} m, L2={self.l2} m"
            )

    @property
    def reach(self) -> tuple[float, float]:
        """Open interval (r_min, r_max) of radial positions, m."""
        return self.l3 - self.l1 - self.l2, self.l3 + self.l1 + self.l2

    def radial(self, theta: np.ndarray) -> tuple[float, float]:
        """Radial position r (m) and direction Tθ (rad) of the wafer for motor angles θ (rad)."""
        beta = 0.5 * (theta[0] - theta[1])
        return (self.l1 + self.l2) * np.cos(beta) + self.l3, 0.5 * (theta[0] + theta[1])

    def inverse(self, r: float, direction: float) -> np.ndarray:
        """Motor angles θ (rad) that put the wafer at radial position ``r`` (m), ``direction`` (rad)."""
        lo, hi = self.reach
        if not (np.isfinite(r) and lo < r < hi):
            raise InputError(f"radial position: r = {r!r} m is outside the workspace ({lo:.4g}, {hi:.4g}) m")
        if not np.isfinite(direction):
            raise InputError(f"direction: {direction!r} rad is not a finite angle")
        beta = np.arccos((r - self.l3) / (self.l1 + self.l2))
        return np.array([direction + beta, direction - beta])

    def inverse_derivatives(
        self,
        r: np.ndarray,
        dr: np.ndarray,
        ddr: np.ndarray,
        d: np.ndarray,
        dd: np.ndarray,
        ddd: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact motor angle, velocity and acceleration along a path (r(t), Tθ(t)).

        Parameters are arrays over time: r, ṙ, r̈ (m, m/s, m/s²) and Tθ, dTθ, d²Tθ (rad, rad/s,
        rad/s²). Returns θ, θ̇, θ̈ each of shape (N, 2).
        """
        lo, hi = self.reach
        r = np.asarray(r, dtype=float)
        if np.any(~np.isfinite(r)) or np.any(r <= lo) or np.any(r >= hi):
            bad = r[(~np.isfinite(r)) | (r <= lo) | (r >= hi)][0]
            raise InputError(
                f"trajectory: radial position {bad:.4g} m is outside the workspace ({lo:.4g}, {hi:.4g}) m"
            )
        s = self.l1 + self.l2
        c = (r - self.l3) / s
        beta = np.arccos(c)
        sin_b = np.sin(beta)
        dbeta = -dr / (s * sin_b)
        ddbeta = -(ddr / s + np.cos(beta) * dbeta**2) / sin_b
        theta = np.stack([d + beta, d - beta], axis=-1)
        dtheta = np.stack([dd + dbeta, dd - dbeta], axis=-1)
        ddtheta = np.stack([ddd + ddbeta, ddd - ddbeta], axis=-1)
        return theta, dtheta, ddtheta


def polar_motion(
    r: np.ndarray, dr: np.ndarray, ddr: np.ndarray, d: np.ndarray, dd: np.ndarray, ddd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cartesian position, velocity and acceleration (N, 2) of a point at radius r along direction d.

    p = r e, ṗ = ṙ e + r ḋ e⊥, p̈ = (r̈ − r ḋ²) e + (2 ṙ ḋ + r d̈) e⊥ with e = (cos d, sin d).
    Units: m, m/s, m/s² from m, rad and their time derivatives.
    """
    e = np.stack([np.cos(d), np.sin(d)], axis=-1)
    e_perp = np.stack([-np.sin(d), np.cos(d)], axis=-1)
    col = np.asarray
    p = col(r)[..., None] * e
    v = col(dr)[..., None] * e + col(r * dd)[..., None] * e_perp
    a = col(ddr - r * dd**2)[..., None] * e + col(2 * dr * dd + r * ddd)[..., None] * e_perp
    return p, v, a


def wafer_motion(
    arm: RadialArm, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wafer position, velocity, acceleration (N, 2; m, m/s, m/s²) from motor angles and rates (N, 2)."""
    s = arm.l1 + arm.l2
    beta = 0.5 * (theta[:, 0] - theta[:, 1])
    dbeta = 0.5 * (dtheta[:, 0] - dtheta[:, 1])
    ddbeta = 0.5 * (ddtheta[:, 0] - ddtheta[:, 1])
    r = s * np.cos(beta) + arm.l3
    dr = -s * np.sin(beta) * dbeta
    ddr = -s * (np.cos(beta) * dbeta**2 + np.sin(beta) * ddbeta)
    d, dd, ddd = (0.5 * (x[:, 0] + x[:, 1]) for x in (theta, dtheta, ddtheta))
    return polar_motion(r, dr, ddr, d, dd, ddd)
