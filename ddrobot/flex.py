"""Flexible-mode augmentation: a spring per motor between the encoder side and the link side
(docs/plant.md).

Motor i's encoder side is joined to the link side by a torsional spring K_i and damper c_i, in
motor coordinates. Two readings of the paper's "lowest interfering natural frequency" place the
spring (``plant.flex.reading``):

- ``drive``: the encoder side is the rotor alone (inertia J_i), the link side the whole arm: a
  two-inertia drive whose locked-rotor mode is the interfering one (the encoder sees it as an
  anti-resonance; its own resonance is the fast motor-side mode);
- ``distal``: the encoder side is the rotors with the arm (a stiff direct drive), the link side
  the wafer and a share of the end effector (``distal_fraction``: the blade's modal mass) on a
  spring beyond it, whose lowest free mode — a resonance at the encoder — is the interfering one.

The controller never sees this: it is part of the plant's truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ddrobot.errors import InputError
from ddrobot.model import RobotModel

__all__ = ["FlexibleDrive", "free_modes", "locked_rotor_modes", "sides"]


def sides(model: RobotModel, distal: float | None) -> tuple[RobotModel | None, RobotModel]:
    """The encoder side (None: the rotors alone) and the link side of the springs, in motor
    coordinates; their mass matrices add up to ``model``'s.

    ``distal``: None for the ``drive`` reading; for the ``distal`` reading, the share of the tool
    body (the end effector) beyond the spring, with the payload (:meth:`RobotModel.part`).
    """
    if distal is None:
        return None, model.without_rotors()
    return model.part("proximal", distal), model.part("distal", distal)


def locked_rotor_modes(link_mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Natural frequencies (rad/s, ascending) of the link side with the rotors clamped."""
    eig = scipy.linalg.eigh(np.diag(stiffness), link_mass, eigvals_only=True)
    return np.sqrt(np.maximum(eig, 0.0))


def free_modes(rotor_side: np.ndarray, link_mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Non-zero natural frequencies (rad/s, ascending) of the free encoder side + link system.

    ``rotor_side``: the rotor inertias (n,) or the encoder side's mass matrix (n, n), kg m².
    """
    n = len(stiffness)
    rotor_side = np.asarray(rotor_side, dtype=float)
    rotor_mass = np.diag(rotor_side) if rotor_side.ndim == 1 else rotor_side
    mass = scipy.linalg.block_diag(rotor_mass, link_mass)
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
        cls,
        link_model: RobotModel,
        theta: np.ndarray,
        omega: float,
        zeta: float,
        rotor_model: RobotModel | None = None,
    ) -> FlexibleDrive:
        """Springs K = κ·diag(M_link(θ)) with κ such that the lowest mode is ``omega``.

        Parameters
        ----------
        link_model : RobotModel
            The link side (rotor inertia zero).
        theta : array
            Configuration where the mode is set (rad), mid-stroke r = 0.45 m by convention.
        omega : float
            The lowest locked-rotor natural frequency (``rotor_model`` None: the ``drive``
            reading), or the lowest free natural frequency with ``rotor_model`` as the encoder
            side (the ``distal`` reading), rad/s.
        zeta : float
            Damping ratio; stiffness-proportional damping c = (2ζ/ω)·K gives it exactly to the
            mode at ``omega``, locked-rotor or free (C ∝ the stiffness that mode sees).
        rotor_model : RobotModel, optional
            The encoder side of a ``distal`` split (rotors and the proximal bodies).
        """
        if not (np.isfinite(omega) and omega > 0):
            raise InputError(f"plant.flex.frequency_hz: {omega / (2 * np.pi)!r} Hz must be > 0")
        if not (np.isfinite(zeta) and 0 <= zeta < 1):
            raise InputError(f"plant.flex.damping: {zeta!r} is not allowed; 0 ≤ damping < 1")
        link_mass = link_model.mass_matrix(theta)
        unit = np.diag(link_mass).copy()
        if rotor_model is None:
            lowest = locked_rotor_modes(link_mass, unit)[0]
        else:
            lowest = free_modes(rotor_model.mass_matrix(theta), link_mass, unit)[0]
        kappa = omega**2 / lowest**2
        stiffness = kappa * unit
        return cls(stiffness=stiffness, damping=(2 * zeta / omega) * stiffness)
