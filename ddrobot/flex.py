"""Flexible-mode augmentation: a two-inertia drive per motor (docs/plant.md).

Motor i's rotor (inertia J_i, read by the encoder) is joined to the link side (the rigid arm in
motor coordinates, without rotors) by a torsional spring K_i and damper c_i. The controller never
sees this: it is part of the plant's truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ddrobot.errors import InputError
from ddrobot.model import RobotModel

__all__ = ["FlexibleDrive", "free_modes", "locked_rotor_modes"]


def locked_rotor_modes(link_mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Natural frequencies (rad/s, ascending) of the link side with the rotors clamped."""
    eig = scipy.linalg.eigh(np.diag(stiffness), link_mass, eigvals_only=True)
    return np.sqrt(np.maximum(eig, 0.0))


def free_modes(rotor_inertia: np.ndarray, link_mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Non-zero natural frequencies (rad/s, ascending) of the free rotor + link system."""
    n = len(stiffness)
    mass = scipy.linalg.block_diag(np.diag(rotor_inertia), link_mass)
    k = np.diag(stiffness)
    stiff = np.block([[k, -k], [-k, k]])
    eig = scipy.linalg.eigh(stiff, mass, eigvals_only=True)
    return np.sqrt(np.maximum(np.sort(eig)[n:], 0.0))


@dataclass(frozen=True)
class FlexibleDrive:
    """Spring K (N m/rad) and damper c (N m s/rad) between each rotor and the link side."""

    stiffness: np.ndarray
    damping: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.stiffness, dtype=float)
        c = np.asarray(self.damping, dtype=float)
        if k.ndim != 1 or np.any(~np.isfinite(k)) or np.any(k <= 0):
            raise InputError(f"plant.flex.stiffness: {k.tolist()} N m/rad is not allowed; each must be > 0")
        if c.shape != k.shape or np.any(~np.isfinite(c)) or np.any(c < 0):
            raise InputError(f"plant.flex damping: {c.tolist()} N m s/rad is not allowed; each must be ≥ 0")
        object.__setattr__(self, "stiffness", k)
        object.__setattr__(self, "damping", c)

    @classmethod
    def from_frequency(
        cls, link_model: RobotModel, theta: np.ndarray, omega: float, zeta: float
    ) -> FlexibleDrive:
        """Springs K = κ·diag(M_link(θ)) with κ such that the lowest locked-rotor mode is ``omega``.

        Parameters
        ----------
        link_model : RobotModel
            The link side (rotor inertia zero).
        theta : array
            Configuration where the mode is set (rad), mid-stroke r = 0.45 m by convention.
        omega : float
            Lowest locked-rotor natural frequency, rad/s.
        zeta : float
            Damping ratio of that mode; stiffness-proportional damping c = (2ζ/ω)·K gives it exactly.
        """
        if not (np.isfinite(omega) and omega > 0):
            raise InputError(f"plant.flex.frequency_hz: {omega / (2 * np.pi)!r} Hz must be > 0")
        if not (np.isfinite(zeta) and 0 <= zeta < 1):
            raise InputError(f"plant.flex.damping: {zeta!r} is not allowed; 0 ≤ damping < 1")
        link_mass = link_model.mass_matrix(theta)
        unit = np.diag(link_mass).copy()
        kappa = omega**2 / locked_rotor_modes(link_mass, unit)[0] ** 2
        stiffness = kappa * unit
        return cls(stiffness=stiffness, damping=(2 * zeta / omega) * stiffness)
