"""Bilinear (Tustin) discretization and per-channel stepping of discrete LTI systems.

Every linear block of the controller is held as a :class:`DiscreteSystem`: m channel-wise
systems stacked along a leading channel axis (m = 1: one system shared by every channel) ::

    x[k+1] = Ad x[k] + Bd u[k]
    y[k]   = Cd x[k] + Dd u[k]

:func:`bilinear` is the one discretization routine (plain Tustin as in the paper, optionally
pre-warped); :func:`bilinear_tf` routes transfer functions through it. :meth:`DiscreteSystem.step`
advances n parallel channels (one per motor) held in an :class:`LTIState`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal

from ._common import check_param, check_period, replay

__all__ = ["DiscreteSystem", "LTIState", "bilinear", "bilinear_tf", "connect"]


@dataclass(eq=False)
class LTIState:
    """Mutable state of n parallel channels of one :class:`DiscreteSystem`.

    Attributes
    ----------
    buffer : ndarray, shape (n, nx + nu)
        The state ``x`` in the first ``nx`` columns; the rest is work space for the input.
    nx : int
        Number of states per channel.
    """

    buffer: np.ndarray
    nx: int

    @property
    def x(self) -> np.ndarray:
        """State of every channel, shape (n, nx) (a writable view)."""
        return self.buffer[:, : self.nx]


def _stacked(matrix: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(matrix, dtype=float)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise ValueError(f"{name} must have shape (rows, cols) or (m, rows, cols), got {arr.shape}")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float, order="C")  # a private copy
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class DiscreteSystem:
    """m discrete-time state-space systems with sampling period ``dt``, stacked channel-wise.

    Parameters
    ----------
    Ad, Bd, Cd, Dd : array_like, shapes (m, nx, nx), (m, nx, nu), (m, ny, nx), (m, ny, nu)
        The leading channel axis may be omitted (m = 1). m = 1 serves any number of channels.
    dt : float
        Sampling period (s).
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    dt: float
    nx: int = field(init=False, repr=False)
    nu: int = field(init=False, repr=False)
    ny: int = field(init=False, repr=False)
    _S: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mats = [_stacked(getattr(self, k), k) for k in ("Ad", "Bd", "Cd", "Dd")]
        m = np.broadcast_shapes(*((a.shape[0],) for a in mats))[0]
        Ad, Bd, Cd, Dd = (np.broadcast_to(a, (m, *a.shape[1:])) for a in mats)
        nx, nu, ny = Ad.shape[1], Bd.shape[2], Cd.shape[1]
        if Ad.shape[2] != nx or Bd.shape[1] != nx or Cd.shape[2] != nx or Dd.shape[1:] != (ny, nu):
            shapes = ", ".join(f"{k}: {a.shape}" for k, a in zip("ABCD", mats, strict=True))
            raise ValueError(f"DiscreteSystem: inconsistent matrix shapes ({shapes})")
        stacked = np.concatenate((np.concatenate((Ad, Bd), axis=2), np.concatenate((Cd, Dd), axis=2)), axis=1)
        if not np.all(np.isfinite(stacked)):
            raise ValueError(
                "DiscreteSystem: the coefficients are not all finite (parameters too large or too small "
                "for the sampling period?)"
            )
        values = {"Ad": Ad, "Bd": Bd, "Cd": Cd, "Dd": Dd, "_S": stacked}
        for key, value in values.items():
            object.__setattr__(self, key, _frozen(value))
        object.__setattr__(self, "dt", check_period("DiscreteSystem", self.dt))
        object.__setattr__(self, "nx", nx)
        object.__setattr__(self, "nu", nu)
        object.__setattr__(self, "ny", ny)

    @property
    def channels(self) -> int:
        """Number m of stacked systems (1 = shared by all channels)."""
        return self.Ad.shape[0]

    @cached_property
    def _transfer(self) -> tuple[np.ndarray, np.ndarray]:
        m, nx = self.channels, self.nx
        b = np.empty((m, self.ny, self.nu, nx + 1))
        a = np.empty((m, nx + 1))
        for c in range(m):
            for j in range(self.nu):
                num, den = signal.ss2tf(self.Ad[c], self.Bd[c], self.Cd[c], self.Dd[c], input=j)
                b[c, :, j] = num
                a[c] = den
        return _frozen(b), _frozen(a)

    @property
    def b(self) -> np.ndarray:
        """Numerator coefficients in powers of z⁻¹, shape (m, ny, nu, nx + 1).

        With ``a``: ``sum_k a[c, k] y_i[t-k] = sum_j sum_k b[c, i, j, k] u_j[t-k]``.
        """
        return self._transfer[0]

    @property
    def a(self) -> np.ndarray:
        """Common denominator (characteristic polynomial of Ad) in powers of z⁻¹, a[:, 0] = 1."""
        return self._transfer[1]

    def coefficients(self) -> dict[str, float | list]:
        """Plain-Python coefficients (nested lists, channel axis first) for export to firmware."""
        keys = ("Ad", "Bd", "Cd", "Dd", "b", "a")
        return {"dt": self.dt, **{k: getattr(self, k).tolist() for k in keys}}

    def frequency_response(self, omega: ArrayLike) -> np.ndarray:
        """Complex response at angular frequencies ``omega`` (rad/s), shape (m, ny, nu, len(omega)).

        ``H(z) = Cd (z I - Ad)^-1 Bd + Dd`` evaluated at ``z = exp(j omega dt)``.
        """
        z = np.exp(1j * np.atleast_1d(np.asarray(omega, dtype=float)) * self.dt)
        pencil = z[None, :, None, None] * np.eye(self.nx) - self.Ad[:, None]
        resp = self.Cd[:, None] @ np.linalg.solve(pencil, self.Bd[:, None]) + self.Dd[:, None]
        return np.moveaxis(resp, 1, -1)

    def equilibrium(self, *inputs: ArrayLike) -> LTIState:
        """State at rest under constant inputs (one argument per input, scalar or per channel).

        The number of channels n is the broadcast of ``channels`` and the inputs' lengths. With a
        pole at z = 1 (an integrator) the least-squares solution is used.
        """
        if len(inputs) != self.nu:
            raise ValueError(f"equilibrium: expected {self.nu} inputs, got {len(inputs)}")
        u = np.stack(np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in inputs)), 1)
        n = np.broadcast_shapes((self.channels,), (u.shape[0],))[0]
        try:
            gain = np.linalg.solve(np.eye(self.nx) - self.Ad, self.Bd)
        except np.linalg.LinAlgError:
            gain = np.linalg.pinv(np.eye(self.nx) - self.Ad) @ self.Bd
        x = (gain @ u[:, :, None])[:, :, 0]
        parts = (np.broadcast_to(x, (n, self.nx)), np.broadcast_to(u, (n, self.nu)))
        return LTIState(np.concatenate(parts, axis=1), self.nx)

    def step(self, state: LTIState, *inputs: ArrayLike) -> np.ndarray:
        """Advance ``state`` one sample with inputs u[k] (one argument per input, shape (n,)).

        Returns
        -------
        ndarray, shape (n, ny)
            Outputs y[k] of every channel.
        """
        if len(inputs) != self.nu:
            raise ValueError(f"step: expected {self.nu} inputs, got {len(inputs)}")
        buffer, nx, stacked = state.buffer, self.nx, self._S
        for j, u in enumerate(inputs):
            buffer[:, nx + j] = u
        # [x; y] = [Ad Bd; Cd Dd] [x; u], summed column by column in a fixed order (no BLAS):
        # compiled kernels that step these coefficients reproduce it bit for bit
        out = stacked[:, :, 0] * buffer[:, None, 0]
        for k in range(1, stacked.shape[2]):
            out = out + stacked[:, :, k] * buffer[:, None, k]
        buffer[:, :nx] = out[:, :nx]
        return out[:, nx:]

    def run(self, state: LTIState, *series: ArrayLike) -> np.ndarray:
        """Step through logged inputs (one array of shape (N, n) per input): outputs (N, n, ny)."""
        return replay(self.step, state, series)


def bilinear(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike,
    dt: float,
    *,
    prewarp: ArrayLike | None = None,
) -> DiscreteSystem:
    """Bilinear (Tustin) discretization of continuous state-space systems.

    Substitutes ``s = k (z - 1) / (z + 1)`` with ``k = 2 / dt`` (plain, as the paper) or, with
    pre-warping, ``k = w / tan(w dt / 2)`` so the response at ``w`` is exact. The realization is
    that of ``scipy.signal.cont2discrete(..., method="bilinear")``.

    Parameters
    ----------
    A, B, C, D : array_like
        Continuous matrices, shapes (nx, nx), (nx, nu), (ny, nx), (ny, nu), optionally with a
        leading channel axis (m, ...) for m systems at once.
    dt : float
        Sampling period (s).
    prewarp : float or array_like of shape (m,), optional
        Pre-warping frequency (rad/s), below the Nyquist frequency pi / dt.
    """
    dt = check_period("bilinear", dt)
    A, B, C, D = (_stacked(M, name) for M, name in zip((A, B, C, D), "ABCD", strict=True))
    if prewarp is None:
        period = np.array(dt)
    else:
        w = check_param("bilinear", "prewarp", prewarp, "rad/s", below=np.pi / dt)
        period = 2.0 * np.tan(w * dt / 2.0) / w
    half = (period / 2.0).reshape(-1, 1, 1)
    eye = np.eye(A.shape[-1])
    ima = eye - half * A
    Ad = np.linalg.solve(ima, eye + half * A)
    Bd = np.linalg.solve(ima, 2.0 * half * B)
    Cd = np.swapaxes(np.linalg.solve(np.swapaxes(ima, 1, 2), np.swapaxes(C, 1, 2)), 1, 2)
    Dd = D + 0.5 * (C @ Bd)
    return DiscreteSystem(Ad, Bd, Cd, Dd, dt)


def bilinear_tf(
    num: ArrayLike, den: ArrayLike, dt: float, *, prewarp: ArrayLike | None = None
) -> DiscreteSystem:
    """Bilinear discretization of proper transfer functions num(s) / den(s).

    Parameters
    ----------
    num, den : array_like
        Coefficients in descending powers of s, shape (k,) or (m, k) for m channels.
    dt : float
        Sampling period (s).
    prewarp : float or array_like of shape (m,), optional
        Pre-warping frequency (rad/s), see :func:`bilinear`.
    """
    num, den = (np.atleast_2d(np.asarray(p, dtype=float)) for p in (num, den))
    m = np.broadcast_shapes((num.shape[0],), (den.shape[0],))[0]
    num, den = np.broadcast_to(num, (m, num.shape[1])), np.broadcast_to(den, (m, den.shape[1]))
    realizations = [signal.tf2ss(n, d) for n, d in zip(num, den, strict=True)]
    A, B, C, D = (np.stack(parts) for parts in zip(*realizations, strict=True))
    return bilinear(A, B, C, D, dt, prewarp=prewarp)


def connect(
    systems: Sequence[DiscreteSystem],
    inputs: Sequence[ArrayLike],
    outputs: ArrayLike,
    nu: int,
) -> DiscreteSystem:
    """Interconnect discrete systems without algebraic loops into one system.

    Signals are numbered: the ``nu`` external inputs first, then the outputs of ``systems[0]``,
    ``systems[1]``, ... in order. System i's input is ``inputs[i] @ s`` with ``inputs[i]`` of shape
    (nu_i, number of signals defined before system i); the result's output is ``outputs @ s``
    over all signals. The state is the concatenation of the systems' states.
    """
    dt = systems[0].dt
    m = np.broadcast_shapes(*((s.channels,) for s in systems))[0]
    nx_total = sum(s.nx for s in systems)
    sig_x = np.zeros((m, nu, nx_total))  # signals = sig_x @ X + sig_u @ u
    sig_u = np.broadcast_to(np.eye(nu), (m, nu, nu))
    rows_a, rows_b, offset = [], [], 0
    for block, wiring in zip(systems, inputs, strict=True):
        if block.dt != dt:
            raise ValueError(f"connect: sampling periods differ ({block.dt} s and {dt} s)")
        wiring = np.asarray(wiring, dtype=float)
        if wiring.shape != (block.nu, sig_x.shape[1]):
            raise ValueError(f"connect: wiring of shape {wiring.shape}, needed {(block.nu, sig_x.shape[1])}")
        select = np.zeros((block.nx, nx_total))
        select[:, offset : offset + block.nx] = np.eye(block.nx)
        in_x, in_u = wiring @ sig_x, wiring @ sig_u
        rows_a.append(block.Ad @ select + block.Bd @ in_x)
        rows_b.append(block.Bd @ in_u)
        sig_x = np.concatenate((sig_x, block.Cd @ select + block.Dd @ in_x), axis=1)
        sig_u = np.concatenate((sig_u, block.Dd @ in_u), axis=1)
        offset += block.nx
    outputs = np.asarray(outputs, dtype=float)
    return DiscreteSystem(
        np.concatenate(rows_a, axis=1),
        np.concatenate(rows_b, axis=1),
        outputs @ sig_x,
        outputs @ sig_u,
        dt,
    )
