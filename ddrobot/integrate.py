"""Integration of the plant over one servo period with the torque held (zero-order hold).

``"rk4"``: fixed-step classical Runge–Kutta, ``substeps`` steps per period (the default; the
compiled loop runs the same scheme). The scipy methods are the adaptive references. A step that
needs more than ``max_evaluations`` right-hand sides (a stiff or diverging state: the adaptive
methods shrink their steps without end) raises :class:`IntegrationError`, which the loop reports as
divergence, so every run ends after a bounded number of evaluations per servo period.
"""

from __future__ import annotations

import signal
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
from scipy.integrate import ode, solve_ivp

from ddrobot.errors import InputError

__all__ = ["INTEGRATORS", "MAX_EVALUATIONS", "IntegrationError", "Stepper"]

SOLVE_IVP_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
ODE_METHODS = ("ode:dopri5", "ode:dop853", "ode:lsoda", "ode:vode")
FIXED_STEP = ("rk4",)
INTEGRATORS = FIXED_STEP + SOLVE_IVP_METHODS + ODE_METHODS
MAX_EVALUATIONS = 10_000  # right-hand sides per servo period (tight dop853 at rtol 1e-10 needs < 100)
# Right-hand sides per internal step of scipy.integrate.ode's Fortran methods, which cannot be
# stopped from the right-hand side (an exception raised there crashes the interpreter): their
# ``nsteps`` bounds them instead.
_ODE_EVALUATIONS_PER_STEP = {"ode:dopri5": 6, "ode:dop853": 12, "ode:lsoda": 4, "ode:vode": 4}

Rhs = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


class IntegrationError(RuntimeError):
    """The integrator could not advance (the state is diverging or the problem is too stiff)."""


@contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM wait while a Fortran solver runs (at most ``max_evaluations`` right-hand
    sides): Python handlers run between its callbacks otherwise, and their exceptions must not
    reach it. The held signal arrives as soon as the solver returns."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class Stepper:
    """Advances y over [t, t + dt] with the input u held, by a named integrator.

    ``"rk4"``: ``substeps`` classical RK4 steps; ``"RK45"`` etc. go through
    ``scipy.integrate.solve_ivp``; ``"ode:dopri5"`` etc. through ``scipy.integrate.ode`` (a
    compiled loop: lower overhead per servo period). ``rtol``/``atol`` apply to scipy's methods.
    A step needing more than ``max_evaluations`` right-hand sides raises IntegrationError.
    """

    def __init__(
        self,
        rhs: Rhs,
        method: str,
        rtol: float,
        atol: float,
        substeps: int = 2,
        max_evaluations: int = MAX_EVALUATIONS,
    ) -> None:
        if method not in INTEGRATORS:
            raise InputError(
                f"sim.integrator: {method!r} is not allowed; use one of {', '.join(INTEGRATORS)}"
            )
        for name, tol in (("sim.rtol", rtol), ("sim.atol", atol)):
            if not (np.isfinite(tol) and 0 < tol < 1):
                raise InputError(f"{name}: {tol!r} is not allowed; 0 < tolerance < 1")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise InputError(f"sim.substeps: {substeps!r} is not allowed; a whole number ≥ 1")
        if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
            raise ValueError(f"Stepper: max_evaluations must be a whole number ≥ 1, got {max_evaluations!r}")
        self.method, self.rtol, self.atol, self.substeps = method, rtol, atol, substeps
        self.max_evaluations = max_evaluations
        self.evaluations = 0  # right-hand-side calls so far (the cost driver)
        self._in_step = 0  # right-hand-side calls of the current step
        self._rhs = rhs
        self._u = np.zeros(0)
        self._ode = None
        self._raised: BaseException | None = None
        if method.startswith("ode:"):
            nsteps = max(1, max_evaluations // _ODE_EVALUATIONS_PER_STEP[method])
            self._ode = ode(self._ode_rhs)
            self._ode.set_integrator(method[4:], rtol=rtol, atol=atol, nsteps=nsteps)

    def _ode_rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        """The right-hand side as scipy's Fortran ``ode`` methods call it. An exception must never
        reach them (it crashes the interpreter or leaves the solver looping): it is kept, NaN makes
        the solver give up within ``nsteps``, and :meth:`step` raises it once the solver returns."""
        if self._raised is not None:
            return np.full_like(y, np.nan)
        try:
            return self._counted(t, y, self._u)
        except BaseException as exc:  # re-raised by step()
            self._raised = exc
            return np.full_like(y, np.nan)

    def _counted(self, t: float, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        self._in_step += 1
        return self._rhs(t, y, u)

    def rhs(self, t: float, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The counted right-hand side; IntegrationError past ``max_evaluations`` in one step."""
        if self._in_step >= self.max_evaluations:
            raise IntegrationError(
                f"{self.method}: more than {self.max_evaluations} right-hand-side evaluations in one "
                f"servo period at t = {t:.6f} s (the state is diverging or the problem too stiff)"
            )
        return self._counted(t, y, u)

    def step(self, t: float, y: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The state at t + dt (s) from y at t with input u held."""
        self._in_step = 0
        if self.method == "rk4":
            return self._rk4(t, y, u, dt)
        if self._ode is not None:
            self._u = u
            self._ode.set_initial_value(y, t)
            self._raised = None
            with warnings.catch_warnings(), _signals_held():
                warnings.simplefilter("ignore")  # "larger nsteps is needed": raised below instead
                y1 = self._ode.integrate(t + dt)
            if self._raised is not None:
                raised, self._raised = self._raised, None
                raise raised
            if not self._ode.successful():
                raise IntegrationError(
                    f"{self.method} failed at t = {t:.6f} s after {self._in_step} right-hand-side "
                    "evaluations (the state is diverging or the problem too stiff)"
                )
            return y1
        sol = solve_ivp(
            self.rhs, (t, t + dt), y, method=self.method, rtol=self.rtol, atol=self.atol, args=(u,)
        )
        if sol.status < 0:
            raise IntegrationError(f"{self.method} failed at t = {t:.6f} s: {sol.message}")
        return sol.y[:, -1]

    def _rk4(self, t: float, y: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        h = dt / self.substeps
        y = np.array(y, dtype=float)
        for s in range(self.substeps):
            ts = t + s * h
            k1 = self._counted(ts, y, u)  # a fixed number per step: no cap
            k2 = self._counted(ts + 0.5 * h, y + 0.5 * h * k1, u)
            k3 = self._counted(ts + 0.5 * h, y + 0.5 * h * k2, u)
            k4 = self._counted(ts + h, y + h * k3, u)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y
