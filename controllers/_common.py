"""Parameter checks and the offline replay loop shared by the controller blocks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def check_period(owner: str, dt: float) -> float:
    """Return the sampling period ``dt`` (s) as a float after checking it is finite and > 0."""
    try:
        value = float(dt)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value > 0.0):
        raise ValueError(f"{owner}: dt must be a finite sampling period > 0 s, got {dt!r}")
    return value


def check_param(
    owner: str,
    name: str,
    value: ArrayLike,
    unit: str,
    *,
    allow_zero: bool = False,
    below: float | None = None,
) -> np.ndarray:
    """Return a read-only float array of shape () or (n,) holding a checked positive parameter.

    Parameters
    ----------
    owner, name, unit
        Used in the error message (block, field and unit of the parameter).
    value
        A scalar or one value per motor.
    allow_zero
        Accept 0 (``>= 0``) instead of requiring ``> 0``.
    below
        Exclusive upper bound (e.g. the Nyquist frequency), or None.
    """
    allowed = ">= 0" if allow_zero else "> 0"
    if below is not None:
        allowed += f" and < {below:.6g}"
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.array(np.nan)
    low_ok = arr >= 0.0 if allow_zero else arr > 0.0
    high_ok = True if below is None else arr < below
    if not (arr.ndim <= 1 and arr.size > 0 and np.all(np.isfinite(arr) & low_ok & high_ok)):
        raise ValueError(
            f"{owner}: {name} must be {allowed} {unit} (finite; a scalar or one value per motor), "
            f"got {value!r}"
        )
    arr.setflags(write=False)
    return arr


def per_channel(owner: str, **params: np.ndarray) -> list[np.ndarray]:
    """Broadcast scalar or per-motor parameters to a common shape (m,), m = 1 for all-scalar."""
    try:
        arrays = np.broadcast_arrays(*(np.atleast_1d(p) for p in params.values()))
    except ValueError:
        shapes = ", ".join(f"{k}: {np.shape(v)}" for k, v in params.items())
        raise ValueError(
            f"{owner}: per-motor parameters must be scalars or arrays of one common length, "
            f"got shapes {shapes}"
        ) from None
    return [np.array(a, dtype=float) for a in arrays]


def check_nyquist(owner: str, name: str, value: np.ndarray, dt: float) -> None:
    """ValueError unless the checked frequency ``value`` (rad/s) is below the Nyquist frequency pi / dt."""
    nyquist = np.pi / dt
    if not np.all(value < nyquist):
        raise ValueError(
            f"{owner}: {name} must be below the Nyquist frequency pi / dt = {nyquist:.6g} rad/s, "
            f"got {value.tolist()!r}"
        )


def second_order(block: Any) -> tuple[float, np.ndarray, np.ndarray]:
    """Check a second-order block's ``dt``, ``omega`` (rad/s, below the Nyquist frequency) and
    ``zeta``; store the checked values.

    Returns dt and the per-channel (m,) natural frequency and damping ratio.
    """
    owner = type(block).__name__
    dt = check_period(owner, block.dt)
    omega = check_param(owner, "omega", block.omega, "rad/s")
    check_nyquist(owner, "omega", omega, dt)
    zeta = check_param(owner, "zeta", block.zeta, "(dimensionless)")
    for name, value in (("dt", dt), ("omega", omega), ("zeta", zeta)):
        object.__setattr__(block, name, value)
    w, z = per_channel(owner, omega=omega, zeta=zeta)
    return dt, w, z


def replay(step: Callable[..., Any], state: Any, series: Sequence[ArrayLike]) -> Any:
    """Call ``step(state, *row)`` for each row of the logged ``series`` and stack the outputs.

    Outputs that are (nested) NamedTuples are stacked field by field, so the result has the same
    type as one step's output with a leading time axis of length N.
    """
    outputs = [step(state, *row) for row in zip(*series, strict=True)]
    if not outputs:
        raise ValueError("run: the logged inputs hold no samples (N = 0)")
    return _stack(outputs)


def _stack(items: list[Any]) -> Any:
    first = items[0]
    if isinstance(first, tuple):
        return type(first)(*(_stack(list(column)) for column in zip(*items, strict=True)))
    return np.stack(items)
