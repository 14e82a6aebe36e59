"""Physical validity of rigid-body inertias (neither Pinocchio nor yourdfpy checks it)."""

from __future__ import annotations

import numpy as np

from ddrobot.errors import InputError

__all__ = ["inertia_tensor", "thin_disk_tensor", "validate_inertia"]

_REL_TOL = 1e-9


def thin_disk_tensor(izz: float) -> np.ndarray:
    """CG inertia tensor (kg m²) of a thin disk in the xy plane with polar moment ``izz``."""
    return np.diag([0.5 * izz, 0.5 * izz, izz])


def inertia_tensor(inertia: float | np.ndarray) -> np.ndarray:
    """A 3×3 CG tensor (kg m²) from a 3×3 array, or from a scalar z moment read as a thin disk."""
    arr = np.asarray(inertia, dtype=float)
    if arr.ndim == 0:
        return thin_disk_tensor(float(arr))
    if arr.shape != (3, 3):
        raise InputError(f"inertia: shape {arr.shape} is not allowed; give a number (kg m²) or 3×3")
    return arr


def validate_inertia(name: str, mass: float, tensor: np.ndarray, *, allow_zero: bool = True) -> None:
    """Check that a body's mass (kg) and CG inertia tensor (kg m²) are physically possible.

    Rules: mass ≥ 0 (> 0 unless ``allow_zero``); a massless body has a zero tensor; a zero tensor
    with mass is a point mass (URDFs give frame links one, e.g. SO-101's 1e-9 kg
    ``gripper_frame_link``); otherwise the tensor is symmetric, positive definite, and its principal
    moments obey the triangle inequality I_a ≤ I_b + I_c.

    Raises
    ------
    InputError
        Naming the body, the offending value and the rule.
    """
    if not np.isfinite(mass) or mass < 0 or (mass == 0 and not allow_zero):
        allowed = "≥ 0" if allow_zero else "> 0"
        raise InputError(f"{name}: mass {mass!r} kg is not allowed; it must be finite and {allowed}")
    tensor = np.asarray(tensor, dtype=float)
    if not np.all(np.isfinite(tensor)):
        raise InputError(f"{name}: inertia tensor has non-finite entries")
    scale = max(float(np.max(np.abs(tensor))), 1e-300)
    if mass == 0:
        if np.max(np.abs(tensor)) > 0:
            raise InputError(f"{name}: a massless body must have a zero inertia tensor")
        return
    if not np.any(tensor):
        return  # a point mass: principal moments 0, 0, 0 (the triangle inequality's limit)
    if np.max(np.abs(tensor - tensor.T)) > _REL_TOL * scale:
        raise InputError(f"{name}: inertia tensor is not symmetric")
    moments = np.linalg.eigvalsh(tensor)
    if moments[0] <= 0:
        raise InputError(
            f"{name}: inertia tensor is not positive definite (principal moments "
            f"{', '.join(f'{m:.4g}' for m in moments)} kg m²); all must be > 0"
        )
    a, b, c = moments
    if c > (a + b) * (1 + _REL_TOL):
        raise InputError(
            f"{name}: principal moments {a:.4g}, {b:.4g}, {c:.4g} kg m² violate the triangle "
            "inequality (each must be ≤ the sum of the other two)"
        )
