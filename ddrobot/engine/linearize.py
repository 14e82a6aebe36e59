"""The plant linearized from the generated engine's Jacobians: what ``ddrobot analyze`` uses.

:func:`linearize` is :meth:`ddrobot.plant.Plant.linearize` (the rest under gravity of
:meth:`~ddrobot.plant.Plant.equilibrium`, the Coulomb slope as asked) with A = ∂f/∂y and
B = ∂f/∂u from CasADi's automatic differentiation of the plant's symbolic right-hand side
(:func:`ddrobot.engine.symbolic.plant_jacobians`), evaluated numerically: no C compiler needed.
The Jacobian function is built once per plant structure in a process (0.15–0.7 s), then costs
0.2–0.4 ms a call. A robot whose joints the generated dynamics do not implement gets
:meth:`Plant.linearize`'s central differences instead (``method`` says which).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import numpy as np

from ddrobot.engine.parameters import plant_parameters, plant_structure
from ddrobot.fast_dynamics import UnsupportedModel
from ddrobot.fast_loop import plant_kernel
from ddrobot.plant import Linearization, Plant

__all__ = ["linearize"]

_JACOBIANS: OrderedDict[str, Any] = OrderedDict()  # per plant structure; parameters at run time
JACOBIANS_KEPT = 16


def _jacobians(plant: Plant) -> tuple[Any, np.ndarray]:
    """The Jacobian function of ``plant``'s structure and its runtime parameters (UnsupportedModel
    for joints the generated dynamics do not implement)."""
    pk = plant_kernel(plant)
    key = hashlib.sha256(repr(plant_structure(pk, plant.n_states)).encode()).hexdigest()
    if key not in _JACOBIANS:
        from ddrobot.engine.symbolic import plant_jacobians, plant_model

        _JACOBIANS[key] = plant_jacobians(plant_model(pk, plant.n_states))
        if len(_JACOBIANS) > JACOBIANS_KEPT:
            _JACOBIANS.popitem(last=False)
    return _JACOBIANS[key], plant_parameters(pk)


def linearize(plant: Plant, theta: np.ndarray, coulomb: str = "zero") -> Linearization:
    """``plant`` linearized at its rest under gravity at link-side motor positions θ (rad, m on a
    prismatic axis), Coulomb slope ``coulomb`` ("zero" or "smoothed", as
    :meth:`Plant.linearize`), from the generated Jacobians.

    Returns
    -------
    Linearization
        A (n_states × n_states, 1/s and 1/s²), B (n_states × n, per N m), the equilibrium
        ``y0``, ``tau0``; ``method`` "automatic", or "differences" for the fallback.
    """
    target = plant.with_coulomb_slope(coulomb)
    try:
        jacobians, parameters = _jacobians(target)
    except UnsupportedModel:
        return plant.linearize(theta, coulomb)
    y0, tau0 = plant.equilibrium(theta)
    da, db = jacobians(0.0, y0, tau0, parameters)
    a, b = np.asarray(da.full(), dtype=float), np.asarray(db.full(), dtype=float)
    return Linearization(a, b, y0, tau0, coulomb, "automatic")
