"""Identification trajectories: a finite Fourier series per motor (Swevers et al. 1997) whose
coefficients minimize the condition number of the base-parameter regressor, then one band-limited
multisine segment per motor for the flexible mode (docs/identification.md).

``trajectory.kind = "fourier"`` plays it (:class:`FourierMove`): with ω_f = 2π ``frequency_hz``,

    θ_i(t) = offset_i + Σ_l [ a_il / (ω_f l) sin(ω_f l t) + b_il / (ω_f l) (1 − cos(ω_f l t)) ]

(a = ``sine``, b = ``cosine``, rad/s, one row per motor) for ``periods`` periods, starting and ending
at rest (Σ_l a_il = 0, Σ_l l b_il = 0); then, motor after motor, a periodic multisine in the
acceleration, Σ_k A_k cos(ω_k τ + φ_k) on the lines k / ``flex_period_s`` inside ``flex_band_hz``
with Schroeder phases and RMS ``flex_acceleration`` (rad/s²), faded in and out over one period by a
C² smoothstep, ``flex_periods`` periods at full amplitude. Every derivative is analytic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddrobot.errors import InputError
from ddrobot.model import RobotModel
from ddrobot.trajectory import Reference

__all__ = ["FOURIER_KEYS", "FourierMove", "fourier_move"]

FOURIER_KEYS = (
    "kind",
    "frequency_hz",
    "periods",
    "offset",
    "sine",
    "cosine",
    "flex_band_hz",
    "flex_period_s",
    "flex_periods",
    "flex_acceleration",
    "settle_s",
)


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """10 s³ − 15 s⁴ + 6 s⁵ on [0, 1] and its first two derivatives in s (0 and 1 outside)."""
    s = np.clip(s, 0.0, 1.0)
    inside = (s > 0) & (s < 1)
    w = s**3 * (10 - 15 * s + 6 * s**2)
    dw = np.where(inside, 30 * s**2 * (1 - s) ** 2, 0.0)
    ddw = np.where(inside, 60 * s * (1 - s) * (1 - 2 * s), 0.0)
    return w, dw, ddw


@dataclass(frozen=True)
class FourierMove:
    """The identification move (module docstring). Arrays: ``offset`` (n,) rad (m), ``sine`` and
    ``cosine`` (n, H) rad/s (m/s), ``flex_acceleration`` (n,) rad/s² (0: no segment for that motor)."""

    frequency_hz: float
    periods: int
    offset: np.ndarray
    sine: np.ndarray
    cosine: np.ndarray
    flex_band_hz: tuple[float, float] = (4.0, 600.0)
    flex_period_s: float = 0.5
    flex_periods: int = 6
    flex_acceleration: np.ndarray | None = None
    kind: str = "fourier"

    @property
    def fourier_duration(self) -> float:
        """s: the Fourier part."""
        return self.periods / self.frequency_hz

    @property
    def segment_duration(self) -> float:
        """s: one motor's multisine segment, fades included."""
        return (self.flex_periods + 2) * self.flex_period_s

    @property
    def flex_motors(self) -> tuple[int, ...]:
        """The motors that get a multisine segment, in order."""
        if self.flex_acceleration is None:
            return ()
        return tuple(int(i) for i in np.flatnonzero(np.asarray(self.flex_acceleration) > 0))

    @property
    def duration(self) -> float:
        """s."""
        return self.fourier_duration + len(self.flex_motors) * self.segment_duration

    def segments(self) -> dict[int, tuple[float, float]]:
        """Per motor with a segment: the start and end (s) of its full-amplitude periods."""
        out = {}
        for k, i in enumerate(self.flex_motors):
            t0 = self.fourier_duration + k * self.segment_duration + self.flex_period_s
            out[i] = (t0, t0 + self.flex_periods * self.flex_period_s)
        return out

    def lines_hz(self) -> np.ndarray:
        """The multisine's frequencies, Hz (multiples of 1 / flex_period_s inside the band)."""
        df = 1.0 / self.flex_period_s
        k = np.arange(int(np.ceil(self.flex_band_hz[0] / df)), int(np.floor(self.flex_band_hz[1] / df)) + 1)
        return k[k > 0] * df

    def check(self, robot: RobotModel, t: np.ndarray) -> None:
        n = robot.nq
        for name, value in (("offset", self.offset), ("sine", self.sine), ("cosine", self.cosine)):
            if len(value) != n:
                raise InputError(
                    f"trajectory.{name}: {len(value)} rows; the robot has {n} motors "
                    f"({', '.join(robot.motor_names)})"
                )
        if self.flex_acceleration is not None and len(self.flex_acceleration) != n:
            raise InputError(
                f"trajectory.flex_acceleration: {len(self.flex_acceleration)} values; "
                f"the robot has {n} motors"
            )

    def fourier(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇, θ̈ of the Fourier part at ``t`` (s, inside it), each (N, n)."""
        w = 2 * np.pi * self.frequency_hz
        harmonics = np.arange(1, self.sine.shape[1] + 1)
        arg = np.outer(t, w * harmonics)  # (N, H)
        s, c = np.sin(arg), np.cos(arg)
        a, b = self.sine, self.cosine  # (n, H)
        theta = self.offset + (s @ (a / (w * harmonics)).T) + ((1 - c) @ (b / (w * harmonics)).T)
        dtheta = c @ a.T + s @ b.T
        ddtheta = -(s @ (a * w * harmonics).T) + c @ (b * w * harmonics).T
        return theta, dtheta, ddtheta

    def multisine(self, tau: np.ndarray, rms: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration of one segment at its local time ``tau`` (s)."""
        f = self.lines_hz()
        om = 2 * np.pi * f
        k = np.arange(1, len(f) + 1)
        phase = -np.pi * k * (k - 1) / len(f)  # Schroeder: a low crest factor
        amp = rms * np.sqrt(2.0 / len(f))
        arg = np.outer(tau, om) + phase
        p = -(np.cos(arg) @ (amp / om**2))
        dp = np.sin(arg) @ (amp / om)
        ddp = np.cos(arg) @ np.full(len(f), amp)
        period, total = self.flex_period_s, self.segment_duration
        up, dup, ddup = _smoothstep(tau / period)
        down, ddown, dddown = _smoothstep((total - tau) / period)
        w = up * down
        dw = dup * down / period - up * ddown / period
        ddw = ddup * down / period**2 - 2 * dup * ddown / period**2 + up * dddown / period**2
        return w * p, dw * p + w * dp, ddw * p + 2 * dw * dp + w * ddp

    def sample(self, t: np.ndarray, robot: RobotModel) -> Reference:
        from ddrobot.references import sample_times, tool_positions

        t = sample_times(t)
        self.check(robot, t)
        n = robot.nq
        tf = self.fourier_duration
        theta, dtheta, ddtheta = (np.zeros((len(t), n)) for _ in range(3))
        inside = t < tf
        theta[inside], dtheta[inside], ddtheta[inside] = self.fourier(t[inside])
        theta[~inside] = self.fourier(np.array([tf]))[0][0]  # at rest where the Fourier part ends
        for k, i in enumerate(self.flex_motors):
            t0 = tf + k * self.segment_duration
            seg = (t >= t0) & (t < t0 + self.segment_duration)
            p, dp, ddp = self.multisine(t[seg] - t0, float(self.flex_acceleration[i]))
            theta[seg, i] += p
            dtheta[seg, i] += dp
            ddtheta[seg, i] += ddp
        return Reference(
            t=t, theta=theta, dtheta=dtheta, ddtheta=ddtheta, tool_position=tool_positions(robot, theta)
        )

    def table(self) -> dict[str, Any]:
        """The move as a scenario's ``trajectory`` table."""
        out: dict[str, Any] = {
            "kind": "fourier",
            "frequency_hz": float(self.frequency_hz),
            "periods": int(self.periods),
            "offset": [float(v) for v in self.offset],
            "sine": [[float(v) for v in row] for row in self.sine],
            "cosine": [[float(v) for v in row] for row in self.cosine],
        }
        if self.flex_motors:
            out |= {
                "flex_band_hz": [float(v) for v in self.flex_band_hz],
                "flex_period_s": float(self.flex_period_s),
                "flex_periods": int(self.flex_periods),
                "flex_acceleration": [float(v) for v in self.flex_acceleration],
            }
        return out


def _matrix(name: str, value: Any) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        m = np.array([])
    if m.ndim != 2 or m.size == 0 or not np.all(np.isfinite(m)):
        raise InputError(
            f"trajectory.{name}: {value!r} is not allowed; a list of rows (one per motor) of "
            "finite numbers, one per harmonic (rad/s)"
        )
    return m


def fourier_move(settings: Mapping[str, Any]) -> FourierMove:
    """A :class:`FourierMove` from a scenario's ``trajectory`` table (module docstring)."""
    from ddrobot.cartesian import CARTESIAN_KEYS
    from ddrobot.references import JOINT_KEYS, LIFT_KEYS
    from ddrobot.trajectory import TRAJECTORY_KEYS, _number

    others = set(TRAJECTORY_KEYS) | set(JOINT_KEYS) | set(CARTESIAN_KEYS) | set(LIFT_KEYS)
    for key in settings:
        if key not in FOURIER_KEYS and key not in others:
            raise InputError(
                f"trajectory.{key}: unknown key for a fourier move; allowed: {', '.join(FOURIER_KEYS)}"
            )
    if "sine" not in settings or "cosine" not in settings or "offset" not in settings:
        raise InputError(
            "trajectory: a fourier move needs offset, sine and cosine (ddrobot excite writes them)"
        )
    sine, cosine = _matrix("sine", settings["sine"]), _matrix("cosine", settings["cosine"])
    if sine.shape != cosine.shape:
        raise InputError(
            f"trajectory.cosine: shape {cosine.shape} differs from trajectory.sine's {sine.shape}"
        )
    offset = np.array(
        [_number(f"trajectory.offset[{i}]", v, "rad") for i, v in enumerate(settings["offset"])]
    )
    if len(offset) != len(sine):
        raise InputError(f"trajectory.offset: {len(offset)} values; trajectory.sine has {len(sine)} rows")
    freq = _number("trajectory.frequency_hz", settings.get("frequency_hz", 0.1), "Hz")
    periods = settings.get("periods", 1)
    if not isinstance(periods, int) or isinstance(periods, bool) or periods < 1 or freq <= 0:
        raise InputError(
            f"trajectory.periods: {periods!r} is not allowed; a whole number ≥ 1 (and frequency_hz > 0)"
        )
    h = np.arange(1, sine.shape[1] + 1)
    if np.any(np.abs(sine.sum(axis=1)) > 1e-9) or np.any(np.abs(cosine @ h) > 1e-9):
        raise InputError(
            "trajectory.sine: the series must start at rest (Σ sine = 0 and Σ l cosine_l = 0 per motor)"
        )
    accel = settings.get("flex_acceleration")
    flex = (
        None
        if accel is None
        else np.array([_number("trajectory.flex_acceleration", v, "rad/s²") for v in accel])
    )
    if flex is not None and (len(flex) != len(offset) or np.any(flex < 0)):
        raise InputError(
            f"trajectory.flex_acceleration: {list(accel)!r} is not allowed; one value ≥ 0 per motor"
        )
    band = settings.get("flex_band_hz", [4.0, 600.0])
    if not (isinstance(band, list) and len(band) == 2 and 0 < band[0] < band[1]):
        raise InputError(f"trajectory.flex_band_hz: {band!r} is not allowed; [low, high] Hz, 0 < low < high")
    period = _number("trajectory.flex_period_s", settings.get("flex_period_s", 0.5), "s")
    flex_periods = settings.get("flex_periods", 6)
    if period <= 0 or not isinstance(flex_periods, int) or flex_periods < 1:
        raise InputError("trajectory.flex_periods: a whole number ≥ 1 with flex_period_s > 0")
    return FourierMove(
        freq,
        int(periods),
        offset,
        sine,
        cosine,
        (float(band[0]), float(band[1])),
        period,
        int(flex_periods),
        flex,
    )


# ----------------------------------------------------------------------------- the design
