"""The plant: the truth the controller does not know (docs/plant.md).

A rigid arm (a RobotModel, possibly with parameters the controller's model lacks), optionally
augmented by a flexible drive per motor, with rotor-side friction and torque ripple, a load-torque
disturbance on the link side, motor torque limits and an optional first-order current-loop lag.

With ``distal`` (the ``distal`` reading of the interfering mode, :mod:`ddrobot.flex`) the encoder
side is the rotors with the arm, and the link side the wafer and a share of the end effector.

State vector y (n motors): rigid ``[θ, θ̇]``; flexible ``[θ_rotor, θ_link, θ̇_rotor, θ̇_link]``;
with a current-loop lag the applied motor torque is appended. Units: rad, rad/s, N m.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ddrobot.errors import InputError
from ddrobot.flex import FlexibleDrive, free_modes, locked_rotor_modes, sides
from ddrobot.model import RobotModel

__all__ = ["COULOMB_SLOPES", "Friction", "Linearization", "LoadDisturbance", "Plant", "PlantParams", "Ripple"]

COULOMB_SLOPES = ("zero", "smoothed")  # how Plant.linearize takes the Coulomb friction at rest


@dataclass(frozen=True)
class Friction:
    """Rotor-side friction: Coulomb (N m, smoothed by tanh over ``smoothing`` rad/s) + viscous (N m s/rad)."""

    coulomb: np.ndarray
    viscous: np.ndarray
    smoothing: float = 0.05

    def torque(self, velocity: np.ndarray) -> np.ndarray:
        """Friction torque opposing the rotor velocity (rad/s), N m."""
        return self.coulomb * np.tanh(velocity / self.smoothing) + self.viscous * velocity


@dataclass(frozen=True)
class Ripple:
    """Motor torque ripple A·sin(k·θ_rotor): amplitude A (N m; N on a linear motor) and
    wavenumber k per motor: N cycles per revolution of a rotary motor (k = N rad/rad), 2π times
    the cycles per metre of a linear one (rad/m). A number is the same for every motor."""

    amplitude: np.ndarray
    wavenumber: np.ndarray | float = 36.0

    def torque(self, rotor_angle: np.ndarray) -> np.ndarray:
        """Ripple torque at the rotor position (rad or m), N m (N)."""
        return self.amplitude * np.sin(self.wavenumber * rotor_angle)


@dataclass(frozen=True)
class LoadDisturbance:
    """Load torque on the link side (N m): a step at ``start_s`` plus an optional sine."""

    step: np.ndarray
    start_s: float = 0.0
    sine_amplitude: np.ndarray | None = None
    sine_frequency: float = 0.0  # rad/s

    def torque(self, t: float) -> np.ndarray:
        """Load torque at time t (s), N m."""
        out = self.step if t >= self.start_s else 0.0 * self.step
        if self.sine_amplitude is not None and t >= self.start_s:
            out = out + self.sine_amplitude * np.sin(self.sine_frequency * (t - self.start_s))
        return out


@dataclass(frozen=True)
class PlantParams:
    """Disturbances and drive limits of the plant; each term can be switched off."""

    friction: Friction | None = None
    ripple: Ripple | None = None
    load: LoadDisturbance | None = None
    torque_limit: np.ndarray | None = None  # N m per motor
    current_lag_s: float = 0.0  # first-order current-loop time constant, s (0 = ideal)


@dataclass
class Plant:
    """Rigid or flexible arm with disturbances; ``rhs`` is the ODE right-hand side.

    Parameters
    ----------
    model : RobotModel
        The true rigid arm, rotor inertias included.
    flex : FlexibleDrive or None
        Spring-damper between each rotor and the link side; None for a rigid drive.
    params : PlantParams
        Friction, ripple, load, torque limit, current-loop lag.
    distal : float, optional
        With ``flex``: None for the ``drive`` reading (the springs between the rotors and the whole
        arm); a share of the end effector for the ``distal`` reading (the springs between the arm,
        rotors included, and that share with the payload: :func:`ddrobot.flex.sides`).
    """

    model: RobotModel
    flex: FlexibleDrive | None = None
    params: PlantParams = field(default_factory=PlantParams)
    distal: float | None = None

    def __post_init__(self) -> None:
        n = self.model.nq
        self.n = n
        # the encoder side: None for the rotors alone, else a model of rotors + proximal bodies
        self.rotor_model, self.link_model = (
            sides(self.model, self.distal) if self.flex is not None else (None, self.model)
        )
        self.rotor_inertia = self.model.rotor_inertia
        if self.flex is not None and np.any(self.rotor_inertia <= 0):
            raise InputError("plant.flex: a flexible drive needs rotor inertias > 0 (robot.rotor_inertia)")
        if self.params.current_lag_s < 0:
            raise InputError(f"plant.current_loop_lag_s: {self.params.current_lag_s} must be ≥ 0")
        if self.flex is not None:
            k, c = np.diag(self.flex.stiffness), np.diag(self.flex.damping)
            self._spring = np.hstack([k, -k, c, -c])
        self.n_mech = 4 * n if self.flex is not None else 2 * n
        self.n_states = self.n_mech + (n if self.params.current_lag_s > 0 else 0)

    # ---------------------------------------------------------------- state access
    def initial_state(self, theta0: np.ndarray) -> np.ndarray:
        """At rest at motor angles θ0 (rad), springs relaxed, no torque applied."""
        y = np.zeros(self.n_states)
        n = self.n
        y[:n] = theta0
        if self.flex is not None:
            y[n : 2 * n] = theta0
        return y

    def rotor_angle(self, y: np.ndarray) -> np.ndarray:
        """Rotor (encoder-side) angle, rad."""
        return y[..., : self.n]

    def rotor_velocity(self, y: np.ndarray) -> np.ndarray:
        """Rotor velocity, rad/s."""
        k = 2 * self.n if self.flex is not None else self.n
        return y[..., k : k + self.n]

    def link_angle(self, y: np.ndarray) -> np.ndarray:
        """Link-side angle in motor coordinates, rad (equals the rotor angle when rigid)."""
        return y[..., self.n : 2 * self.n] if self.flex is not None else y[..., : self.n]

    def link_velocity(self, y: np.ndarray) -> np.ndarray:
        """Link-side velocity, rad/s."""
        return y[..., 3 * self.n : 4 * self.n] if self.flex is not None else y[..., self.n : 2 * self.n]

    def applied_torque(self, y: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Motor torque acting on the rotor (after the current-loop lag), N m.

        ``command`` is the torque command already clipped by :meth:`limit`.
        """
        if self.params.current_lag_s > 0:
            return y[self.n_mech :]
        return command

    def limit(self, tau: np.ndarray) -> np.ndarray:
        """Clip a torque command to the drive's limit, N m (once per servo period)."""
        lim = self.params.torque_limit
        return tau if lim is None else np.clip(tau, -lim, lim)

    # ---------------------------------------------------------------- dynamics
    def rhs(self, t: float, y: np.ndarray, command: np.ndarray) -> np.ndarray:
        """dy/dt with the clipped motor torque command (N m, see :meth:`limit`) held over the period."""
        n, p = self.n, self.params
        theta_r = y[:n]
        tau = self.applied_torque(y, command)
        if p.ripple is not None:
            tau = tau + p.ripple.torque(theta_r)
        if p.load is not None:
            load = p.load.torque(t)
        dy = np.empty_like(y)
        if self.flex is None:
            w = y[n : 2 * n]
            if p.friction is not None:
                tau = tau - p.friction.torque(w)
            m, nle = self.model.dynamics(theta_r, w)
            dy[:n] = w
            dy[n : 2 * n] = _solve(m, (tau + load if p.load is not None else tau) - nle)
        else:
            spring = self._spring @ y[: 4 * n]  # K (θ_rotor − θ_link) + c (θ̇_rotor − θ̇_link)
            if p.friction is not None:
                tau = tau - p.friction.torque(y[2 * n : 3 * n])
            m, nle = self.link_model.dynamics(y[n : 2 * n], y[3 * n : 4 * n])
            dy[: 2 * n] = y[2 * n : 4 * n]
            if self.rotor_model is None:
                dy[2 * n : 3 * n] = (tau - spring) / self.rotor_inertia
            else:
                m_r, nle_r = self.rotor_model.dynamics(theta_r, y[2 * n : 3 * n])
                dy[2 * n : 3 * n] = _solve(m_r, tau - spring - nle_r)
            dy[3 * n : 4 * n] = _solve(m, (spring + load if p.load is not None else spring) - nle)
        if p.current_lag_s > 0:
            dy[self.n_mech :] = (command - y[self.n_mech :]) / p.current_lag_s
        return dy

    def energy(self, y: np.ndarray) -> float:
        """Kinetic energy of rotors and links plus spring energy, J."""
        if self.flex is None:
            w = self.rotor_velocity(y)
            return 0.5 * float(w @ self.model.mass_matrix(self.rotor_angle(y)) @ w)
        w_r, w_l = self.rotor_velocity(y), self.link_velocity(y)
        twist = self.rotor_angle(y) - self.link_angle(y)
        link = 0.5 * float(w_l @ self.link_model.mass_matrix(self.link_angle(y)) @ w_l)
        rotor = 0.5 * float(w_r @ self.rotor_mass(self.rotor_angle(y)) @ w_r)
        return link + rotor + 0.5 * float(self.flex.stiffness @ twist**2)

    def rotor_mass(self, theta: np.ndarray) -> np.ndarray:
        """Mass matrix of the encoder side at rotor angles θ (rad), kg m²: diag(J_rotor), or the
        rotors with the proximal bodies."""
        if self.rotor_model is None:
            return np.diag(self.rotor_inertia)
        return self.rotor_model.mass_matrix(theta)

    def natural_frequencies(self, theta: np.ndarray) -> dict[str, list[float]]:
        """Linearized natural frequencies (Hz) at rest at θ (rad).

        ``locked_rotor``: link side with the rotors clamped; ``free``: the non-zero modes of the
        free rotor + link system (the motor-side resonances the encoder sees).
        """
        if self.flex is None:
            return {"locked_rotor": [], "free": []}
        m = self.link_model.mass_matrix(theta)
        hz = 1 / (2 * np.pi)
        return {
            "locked_rotor": (hz * locked_rotor_modes(m, self.flex.stiffness)).tolist(),
            "free": (hz * free_modes(self.rotor_mass(theta), m, self.flex.stiffness)).tolist(),
        }

    def equilibrium(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rest state with the link side at motor positions ``theta`` and the command that holds it.

        Everything is at rest, so friction and damping exert nothing and the link side's bias is its
        gravity g_link(θ) (N m; N on a prismatic axis). Flexible drive: each spring is twisted by
        what it carries, K (θ_rotor − θ_link) = g_link(θ) − load, and the motor holds that spring
        torque plus the encoder side's own gravity (the proximal bodies of the ``distal`` reading,
        at the twisted rotor angles). Rigid drive: the motor holds g(θ) − load. The ripple at the
        rotor angles is taken off the holding torque; the load is the one at t = 0. With a
        current-loop lag the applied torque (the last n states) equals the command. Without
        gravity, load and ripple the springs are relaxed and the torque is zero
        (:meth:`initial_state`). The torque limit is not applied.

        Parameters
        ----------
        theta : (n,) array
            Link-side motor positions, rad (m on a prismatic axis).

        Returns
        -------
        y0 : (n_states,) array
            The rest state (rad, rad/s; N m for the lag states): ``rhs(0, y0, tau0)`` is zero to
            rounding.
        tau0 : (n,) array
            The motor torque command that holds it, N m (N).
        """
        n, p = self.n, self.params
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (n,):
            raise InputError(f"theta: {theta.tolist()} is not allowed; give one value per motor ({n})")
        y = self.initial_state(theta)
        load = np.asarray(p.load.torque(0.0), dtype=float) if p.load is not None else 0.0
        if self.flex is None:
            tau = np.asarray(self.model.gravity(theta), dtype=float) - load
        else:
            carried = np.asarray(self.link_model.gravity(theta), dtype=float) - load
            if np.any(carried):
                y[:n] = theta + carried / self.flex.stiffness
            own = self.rotor_model.gravity(y[:n]) if self.rotor_model is not None else 0.0
            tau = carried + own
        tau = np.broadcast_to(tau, (n,)).astype(float)
        if p.ripple is not None:
            tau = tau - p.ripple.torque(y[:n])
        if p.current_lag_s > 0:
            y[self.n_mech :] = tau
        return y, tau

    def linearize(self, theta: np.ndarray, coulomb: str = "zero") -> Linearization:
        """The plant linearized at its rest under gravity at link-side motor positions θ, by
        central differences of :meth:`rhs`.

        The operating point is :meth:`equilibrium` (springs twisted by gravity, the motors holding
        it), not the relaxed springs of :meth:`initial_state`. Viscous friction, damping, the
        springs, gravity's stiffness, ripple and the current-loop lag are all in A; the torque
        limit is not. :func:`ddrobot.engine.linearize.linearize` gives the same from the generated
        engine's Jacobians (automatic differentiation: what ``ddrobot analyze`` uses); this one
        needs nothing above the plant.

        Parameters
        ----------
        theta : (n,) array
            Link-side motor positions, rad (m on a prismatic axis).
        coulomb : {"zero", "smoothed"}
            The Coulomb friction's slope at zero velocity. ``"zero"`` (default): none; the
            friction is a disturbance of the rest, not a damper (the real, discontinuous law
            has no slope to linearize, and a stuck joint does not damp). ``"smoothed"``: the
            model's tanh slope F_c / ω_s (N m s/rad, ``Friction.smoothing`` ω_s = 0.05 rad/s by
            default) joins the viscous friction, a very stiff damper on a light rotor.

        Returns
        -------
        Linearization
            A (n_states × n_states, 1/s and 1/s²), B (n_states × n, per N m), and the
            equilibrium ``y0``, ``tau0``.
        """
        y0, tau0 = self.equilibrium(theta)
        a, b = self.with_coulomb_slope(coulomb)._differences(y0, tau0)
        return Linearization(a, b, y0, tau0, coulomb, "differences")

    def with_coulomb_slope(self, coulomb: str) -> Plant:
        """The plant to linearize for a Coulomb slope ``coulomb`` (see :meth:`linearize`): itself
        for ``"smoothed"``; for ``"zero"`` a copy whose Coulomb friction is 0 (viscous kept)."""
        if coulomb not in COULOMB_SLOPES:
            raise InputError(
                f"coulomb: {coulomb!r} is not allowed; one of {', '.join(map(repr, COULOMB_SLOPES))}"
            )
        friction = self.params.friction
        if coulomb == "smoothed" or friction is None or not np.any(friction.coulomb):
            return self
        stuck = dataclasses.replace(friction, coulomb=0.0 * np.asarray(friction.coulomb, dtype=float))
        return dataclasses.replace(self, params=dataclasses.replace(self.params, friction=stuck))

    def _differences(
        self, y0: np.ndarray, tau0: np.ndarray, eps: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """(∂rhs/∂y, ∂rhs/∂command) at (``y0``, ``tau0``) by central differences (steps ``eps`` in
        the states; 1 N m in the command, on which the rhs is affine)."""
        a = np.empty((self.n_states, self.n_states))
        for j in range(self.n_states):
            dy = np.zeros(self.n_states)
            dy[j] = eps
            a[:, j] = (self.rhs(0.0, y0 + dy, tau0) - self.rhs(0.0, y0 - dy, tau0)) / (2 * eps)
        b = np.column_stack([(self.rhs(0.0, y0, tau0 + e) - self.rhs(0.0, y0, tau0 - e)) / 2
                             for e in np.eye(self.n)])  # fmt: skip
        return a, b


class Linearization(NamedTuple):
    """:meth:`Plant.linearize`: δẏ = A δy + B δτ about the rest (``y0``, ``tau0``)."""

    a: np.ndarray  # (n_states, n_states): ∂rhs/∂y, 1/s, 1/s² (per rad), per N m s
    b: np.ndarray  # (n_states, n): ∂rhs/∂command, per N m (per N on a prismatic axis)
    y0: np.ndarray  # (n_states,): the rest state, rad, rad/s (N m for the lag states)
    tau0: np.ndarray  # (n,): the command that holds it, N m
    coulomb: str  # the Coulomb slope taken: "zero" or "smoothed"
    method: str  # "automatic" (the generated Jacobians) or "differences" (central, of Plant.rhs)


def _solve(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """M⁻¹ b; closed form for 2×2 (np.linalg.solve costs ~5 µs per call)."""
    if m.shape == (2, 2):
        (a, bb), (c, d) = m.tolist()
        b0, b1 = b.tolist()
        det = a * d - bb * c
        return np.array([(d * b0 - bb * b1) / det, (a * b1 - c * b0) / det])
    return np.linalg.solve(m, b)
