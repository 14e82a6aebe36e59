"""Velocity feedback variants: raw, filtered, observed, synthetic (model correction) and notch.

All estimators run every tick; ``feedback`` selects the one that closes the velocity loop. The
blocks (numerical derivative, corrector low-pass filters, state observer, optional notch) are
interconnected once, at construction, into one discrete system (:func:`connect`), so a tick costs
a single small matrix product whatever the number of estimators.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .discretize import DiscreteSystem, LTIState, connect
from .filters import LowPassFilter, NotchFilter, NumericalDerivative
from .observer import StateObserver

__all__ = [
    "ESTIMATES",
    "EXTERNAL_SIGNALS",
    "FEEDBACK_VARIANTS",
    "Connection",
    "ConnectionTable",
    "VelocityEstimates",
    "VelocityEstimator",
]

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


ESTIMATES = VelocityEstimates._fields[:-1]
"""The estimates' names, in the order of the combined system's outputs (``feedback`` is one of them)."""


EXTERNAL_SIGNALS = ("theta", "v_prev")
"""Names of the combined system's inputs: encoder angle and previous-tick commanded acceleration."""


class Connection(NamedTuple):
    """One row of a :class:`ConnectionTable`: what feeds one input of one block (or one output).

    Attributes
    ----------
    block : the block's name (``"output"`` for the combined system's outputs).
    input : the name of the block's input (or of the estimate, for ``"output"`` rows).
    sources : ``(signal name, gain)`` pairs summed into that input.
    """

    block: str
    input: str
    sources: tuple[tuple[str, float], ...]

    @property
    def expression(self) -> str:
        """The sum of sources as text, e.g. ``"raw - x2"``."""
        terms = []
        for k, (signal, gain) in enumerate(self.sources):
            sign = "-" if gain < 0 else "+"
            magnitude = abs(gain)
            term = signal if magnitude == 1 else f"{magnitude:g}*{signal}"
            terms.append(("-" + term if sign == "-" else term) if k == 0 else f"{sign} {term}")
        return " ".join(terms) if terms else "0"


@dataclass(frozen=True)
class ConnectionTable:
    """How the estimator's blocks are interconnected; ``print()`` it for a readable table.

    Attributes
    ----------
    signals : all signal names in order: the external inputs, then each block's outputs.
    rows : one :class:`Connection` per block input, then one per output of the combined system.
    """

    signals: tuple[str, ...]
    rows: tuple[Connection, ...]

    def __iter__(self) -> Iterator[Connection]:
        return iter(self.rows)

    def __len__(self) -> int:
        return len(self.rows)

    def __str__(self) -> str:
        header = ("block", "input", "from")
        cells = [header] + [(row.block, row.input, row.expression) for row in self.rows]
        widths = [max(len(cell[i]) for cell in cells) for i in range(2)]
        lines = [f"{a:<{widths[0]}}  {b:<{widths[1]}}  {c}".rstrip() for a, b, c in cells]
        lines.insert(1, "-" * max(len(line) for line in lines))
        lines.append(f"signals: {', '.join(self.signals)}")
        return "\n".join(lines)


def _wiring(signals: Sequence[str], *rows: Mapping[str, float]) -> np.ndarray:
    """Matrix of ``len(rows)`` rows over the named ``signals`` from {signal name: gain} rows."""
    index = {name: j for j, name in enumerate(signals)}
    matrix = np.zeros((len(rows), len(signals)))
    for i, row in enumerate(rows):
        for name, gain in row.items():
            matrix[i, index[name]] = gain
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
        synthetic] (+ [notch] with a notch filter), e.g. for frequency-domain analysis; its
        wiring by signal name is :meth:`connection_table`.

    Examples
    --------
    Every estimate of an encoder angle ramping at 0.3 rad/s, and how the blocks are connected:

    >>> import numpy as np
    >>> dt = 5e-4
    >>> observer = StateObserver(2 * np.pi * 40, 0.7, dt)
    >>> estimator = VelocityEstimator(observer, LowPassFilter(2 * np.pi * 20, 0.7, dt))
    >>> t = np.arange(2000)[:, None] * dt
    >>> est = estimator.run(1.0 + 0.3 * t, np.zeros_like(t))
    >>> [round(float(e[-1, 0]), 6) for e in (est.raw, est.filtered, est.observed, est.synthetic)]
    [0.3, 0.3, 0.3, 0.3]
    >>> print(estimator.connection_table())
    block                  input      from
    -----------------------------------------------------
    derivative             theta      theta
    filter F               u          raw
    observer               theta      theta
    observer               v          v_prev
    filter F (correction)  u          raw - x2
    output                 raw        raw
    output                 filtered   F_raw
    output                 observed   x2
    output                 synthetic  x2 + F_raw_minus_x2
    signals: theta, v_prev, raw, F_raw, x1, x2, F_raw_minus_x2
    """

    observer: StateObserver
    lowpass: LowPassFilter
    feedback: str = "model-correction"
    notch: NotchFilter | None = None
    derivative: NumericalDerivative = field(init=False, repr=False)
    discrete: DiscreteSystem = field(init=False, repr=False)
    _select: int = field(init=False, repr=False)
    _connections: ConnectionTable = field(init=False, repr=False)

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
        lowpass = self.lowpass.discrete
        # (block name, system, {input name: {source signal: gain}}, names of the block's outputs);
        # a block's inputs may only use signals defined before it (no algebraic loops)
        blocks = [
            ("derivative", derivative.discrete, {"theta": {"theta": 1}}, ("raw",)),
            ("filter F", lowpass, {"u": {"raw": 1}}, ("F_raw",)),
            ("observer", self.observer.discrete, {"theta": {"theta": 1}, "v": {"v_prev": 1}}, ("x1", "x2")),
            ("filter F (correction)", lowpass, {"u": {"raw": 1, "x2": -1}}, ("F_raw_minus_x2",)),
        ]
        outputs = {
            "raw": {"raw": 1},
            "filtered": {"F_raw": 1},
            "observed": {"x2": 1},
            "synthetic": {"x2": 1, "F_raw_minus_x2": 1},  # the paper's junction x2 + F (raw - x2)
        }
        if self.notch is not None:
            blocks += [
                ("notch N", self.notch.discrete, {"u": {"raw": 1}}, ("N_raw",)),
                ("filter F (notch)", lowpass, {"u": {"N_raw": 1}}, ("F_N_raw",)),
            ]
            outputs["notch"] = {"F_N_raw": 1}
        signals = list(EXTERNAL_SIGNALS)
        systems, inputs, rows = [], [], []
        for name, system, wiring, produced in blocks:
            if len(produced) != system.ny:
                raise RuntimeError(f"VelocityEstimator: {name} has {system.ny} outputs, named {produced}")
            systems.append(system)
            inputs.append(_wiring(signals, *wiring.values()))
            rows += [Connection(name, port, tuple(src.items())) for port, src in wiring.items()]
            signals += produced
        rows += [Connection("output", port, tuple(src.items())) for port, src in outputs.items()]
        combined = connect(systems, inputs, _wiring(signals, *outputs.values()), nu=len(EXTERNAL_SIGNALS))
        object.__setattr__(self, "_connections", ConnectionTable(tuple(signals), tuple(rows)))
        object.__setattr__(self, "derivative", derivative)
        object.__setattr__(self, "discrete", combined)
        object.__setattr__(self, "_select", FEEDBACK_VARIANTS.index(self.feedback))

    @property
    def dt(self) -> float:
        """Sampling period (s)."""
        return self.discrete.dt

    def connection_table(self) -> ConnectionTable:
        """The interconnection of the blocks by signal name; ``print()`` it for a readable table.

        Each row gives a block, one of its inputs and the signals (with gains) summed into it; the
        last rows give the combined system's outputs, e.g. ``synthetic`` from ``x2 + F_raw_minus_x2``.
        """
        return self._connections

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
