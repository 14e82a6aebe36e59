"""Compliance (deflection) feedforward: the rotor reference leads the link reference by the twist.

A flexible drive twists by K⁻¹ M_link θ̈ under acceleration, quasi-statically; no encoder loop
sees it, so the link lags its reference by that much. Commanding the rotor to

    θr,rotor = θr + C θ̈r,   θ̇r,rotor = θ̇r + C θ⃛r,   θ̈r,rotor = θ̈r + C θ⁗r,

with the compliance C ≈ K⁻¹ M_link (s²), puts the link on its reference to first order. The
derivatives of the sampled θ̈r are taken on the servo grid (second-order central differences), as a
drive's trajectory generator would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ComplianceFeedforward"]


@dataclass(frozen=True, eq=False)
class ComplianceFeedforward:
    """Shift a motor reference by the expected twist C θ̈r.

    Parameters
    ----------
    compliance : array_like, shape (n,) or (n, n)
        C, s²: one value per motor (a diagonal) or a full matrix (the twist of motor i per unit
        acceleration of motor j). Zero: no feedforward.

    Examples
    --------
    A constant acceleration of 2 rad/s² with C = 5e-5 s² leads the rotor by 0.1 mrad:

    >>> import numpy as np
    >>> ff = ComplianceFeedforward([5e-5])
    >>> t = np.arange(5) * 5e-4
    >>> acc = np.full((5, 1), 2.0)
    >>> theta, dtheta, ddtheta = ff.rotor_reference(t[:, None] ** 2, 2 * t[:, None], acc, 5e-4)
    >>> [round(float(x), 12) for x in (theta[2, 0] - t[2] ** 2, dtheta[2, 0] - 2 * t[2], ddtheta[2, 0])]
    [0.0001, 0.0, 2.0]
    """

    compliance: ArrayLike

    def __post_init__(self) -> None:
        c = np.asarray(self.compliance, dtype=float)
        if c.ndim == 1:
            c = np.diag(c)
        if c.ndim != 2 or c.shape[0] != c.shape[1] or not np.all(np.isfinite(c)):
            raise ValueError(
                f"ComplianceFeedforward: compliance {np.asarray(self.compliance).tolist()} s² is not "
                "allowed; one finite value per motor or a square matrix"
            )
        c.setflags(write=False)
        object.__setattr__(self, "compliance", c)

    @property
    def active(self) -> bool:
        """False when C is zero (the reference passes unchanged)."""
        return bool(np.any(self.compliance))

    def rotor_reference(
        self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rotor reference (angle rad, velocity rad/s, acceleration rad/s², each (N, n)) of a
        link reference sampled every ``dt`` seconds."""
        if not self.active:
            return theta, dtheta, ddtheta
        ddtheta = np.asarray(ddtheta, dtype=float)
        if len(ddtheta) < 3:
            jerk = snap = np.zeros_like(ddtheta)
        else:
            jerk = np.gradient(ddtheta, dt, axis=0)
            snap = np.gradient(jerk, dt, axis=0)
        c = self.compliance.T
        return theta + ddtheta @ c, dtheta + jerk @ c, ddtheta + snap @ c
