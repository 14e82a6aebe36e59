"""Velocity feedback variants: raw, filtered, observed, synthetic (model correction) and notch.

All estimators run every tick; ``feedback`` selects the one that closes the velocity loop. The
blocks (numerical derivative, corrector low-pass filters, state observer, optional notch) are
interconnected once, at construction, into one discrete system (:func:`connect`), so a tick costs
a single small matrix product whatever the number of estimators.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .discretize import DiscreteSystem, LTIState, connect
from .filters import LowPassFilter, NotchFilter, NumericalDerivative
from .observer import StateObserver

FEEDBACK_VARIANTS = ("raw", "conventional", "observer", "model-correction", "notch")
"""Allowed ``feedback`` names, in the order of the columns of the combined system's output."""


class VelocityEstimates(NamedTuple):
    """Velocity estimates per motor (rad/s), each of shape (n,) (or (N, n) from ``run``).

    Attributes
    ----------
    raw : backward difference of the encoder angle.
    filtered : corrector low-pass filter of ``raw`` (the conventional feedback).
    observed : state observer velocity x2.
    synthetic : ``x2 + F (raw - x2)``, the model-correction feedback.
    notch : low-pass of the notch-filtered ``raw``; NaN when no notch filter is configured.
    feedback : the selected one of the above.
    """

    raw: np.ndarray
    filtered: np.ndarray
    observed: np.ndarray
    synthetic: np.ndarray
    notch: np.ndarray
    feedback: np.ndarray


def _wiring(width: int, *rows: dict[int, float]) -> np.ndarray:
    """Matrix of ``len(rows)`` rows over ``width`` signals from {signal index: gain} rows."""
    matrix = np.zeros((len(rows), width))
    for i, row in enumerate(rows):
        for j, gain in row.items():
            matrix[i, j] = gain
    return matrix


@dataclass(frozen=True, eq=False)
class VelocityEstimator:
    """All velocity estimators of Figs. 2-3 from the encoder angle and the previous-tick v.

    Parameters
    ----------
    observer : StateObserver
        The state observer (eq. 10).
    lowpass : LowPassFilter
        The corrector filter F (eq. 11); three instances of it run (on ``raw``, on ``raw - x2``
        and after the notch), each starting from rest.
    feedback : str
        One of :data:`FEEDBACK_VARIANTS`: ``raw``, ``conventional`` (F raw: observer
        disconnected, the paper's baseline), ``observer`` (x2), ``model-correction`` (synthetic,
        the paper's scheme) or ``notch`` (F N raw; needs ``notch``).
    notch : NotchFilter, optional
        Band-reject filter of the notch estimator.

    All blocks must share one sampling period ``dt``.

    Attributes
    ----------
    derivative : NumericalDerivative
        The backward difference giving ``raw``.
    discrete : DiscreteSystem
        All estimators as one system: inputs [theta, v_prev], outputs [raw, filtered, observed,
        synthetic] (+ [notch] with a notch filter), e.g. for frequency-domain analysis.
    """

    observer: StateObserver
    lowpass: LowPassFilter
    feedback: str = "model-correction"
    notch: NotchFilter | None = None
    derivative: NumericalDerivative = field(init=False, repr=False)
    discrete: DiscreteSystem = field(init=False, repr=False)
    _select: int = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.feedback not in FEEDBACK_VARIANTS:
            raise ValueError(
                f"VelocityEstimator: feedback must be one of {', '.join(FEEDBACK_VARIANTS)}, "
                f"got {self.feedback!r}"
            )
        if self.feedback == "notch" and self.notch is None:
            raise ValueError("VelocityEstimator: feedback 'notch' needs a notch filter, got None")
        for name in ("lowpass", "notch"):
            block = getattr(self, name)
            if block is not None and block.dt != self.observer.dt:
                raise ValueError(
                    f"VelocityEstimator: {name}.dt must equal observer.dt = {self.observer.dt} s, "
                    f"got {block.dt} s"
                )
        derivative = NumericalDerivative(self.observer.dt)
        # signals: 0 theta, 1 v_prev, 2 raw, 3 F raw, 4 x1, 5 x2, 6 F (raw - x2),
        # with a notch 7 N raw, 8 F N raw
        lowpass = self.lowpass.discrete
        systems = [derivative.discrete, lowpass, self.observer.discrete, lowpass]
        inputs = [
            _wiring(2, {0: 1}),  # derivative <- theta
            _wiring(3, {2: 1}),  # corrector filter <- raw
            _wiring(4, {0: 1}, {1: 1}),  # observer <- theta, v_prev
            _wiring(6, {2: 1, 5: -1}),  # corrector filter <- raw - x2
        ]
        outputs = [{2: 1}, {3: 1}, {5: 1}, {5: 1, 6: 1}]  # raw, filtered, observed, synthetic
        if self.notch is not None:
            systems += [self.notch.discrete, lowpass]
            inputs += [_wiring(7, {2: 1}), _wiring(8, {7: 1})]  # notch <- raw, filter <- N raw
            outputs.append({8: 1})
        width = 2 + sum(s.ny for s in systems)
        combined = connect(systems, inputs, _wiring(width, *outputs), nu=2)
        object.__setattr__(self, "derivative", derivative)
        object.__setattr__(self, "discrete", combined)
        object.__setattr__(self, "_select", FEEDBACK_VARIANTS.index(self.feedback))

    @property
    def dt(self) -> float:
        """Sampling period (s)."""
        return self.discrete.dt

    def reset(self, theta0: ArrayLike) -> LTIState:
        """Fresh state at rest at encoder angle ``theta0`` (rad, one per motor).

        The observer starts at x1 = theta0, x2 = 0, the derivative's previous sample at theta0, the
        filters at zero: at rest every estimate starts at 0, without a start-up transient.
        """
        return self.discrete.equilibrium(theta0, 0.0)

    def step(self, state: LTIState, theta: np.ndarray, v_prev: np.ndarray) -> VelocityEstimates:
        """Advance one tick with encoder angle ``theta`` (rad, shape (n,)) and the unit-inertia
        acceleration ``v_prev`` (rad/s²) the motion controller commanded on the previous tick."""
        return self._estimates(self.discrete.step(state, theta, v_prev))

    def run(self, theta: ArrayLike, v_prev: ArrayLike, state: LTIState | None = None) -> VelocityEstimates:
        """Estimate offline from logged ``theta`` and ``v_prev`` (N, n): fields of shape (N, n).

        ``state`` defaults to ``reset(theta[0])``.
        """
        theta = np.asarray(theta, dtype=float)
        state = self.reset(theta[0]) if state is None else state
        return self._estimates(self.discrete.run(state, theta, v_prev))

    def _estimates(self, y: np.ndarray) -> VelocityEstimates:
        notch = y[..., 4] if self.notch is not None else np.full(y.shape[:-1], np.nan)
        return VelocityEstimates(y[..., 0], y[..., 1], y[..., 2], y[..., 3], notch, y[..., self._select])
