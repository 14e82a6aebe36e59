"""Motor encoders: quantized rotor angle with optional Gaussian noise (seeded)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddrobot.errors import InputError

__all__ = ["Encoder"]


@dataclass(frozen=True)
class Encoder:
    """An incremental encoder on each rotor.

    Parameters
    ----------
    counts_per_rev : int
        Counts per revolution (0 = ideal, unquantized angle).
    noise_counts : float
        Standard deviation of additive Gaussian noise before quantization, counts.
    seed : int
        Seed of the noise generator (a run is reproducible).
    counts_per_m : int
        Counts per metre of the linear encoders (default 0.1 µm a count).
    linear : tuple of bool
        Per motor: a linear encoder on a prismatic axis (default: every encoder rotary).
        ``counts_per_rev = 0`` makes every encoder ideal.
    """

    counts_per_rev: int = 2**18
    noise_counts: float = 0.0
    seed: int = 1
    counts_per_m: int = 10_000_000
    linear: tuple[bool, ...] = ()

    def __post_init__(self) -> None:
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev < 0:
            raise InputError(
                f"sensor.counts_per_rev: {self.counts_per_rev!r} is not allowed; a whole number ≥ 0"
            )
        if int(self.counts_per_m) != self.counts_per_m or self.counts_per_m <= 0:
            raise InputError(f"sensor.counts_per_m: {self.counts_per_m!r} is not allowed; a whole number > 0")
        if not (np.isfinite(self.noise_counts) and self.noise_counts >= 0):
            raise InputError(f"sensor.noise_counts: {self.noise_counts!r} is not allowed; it must be ≥ 0")
        if self.noise_counts > 0 and self.counts_per_rev == 0:
            raise InputError("sensor.noise_counts: noise is in counts, so counts_per_rev must be > 0")

    @property
    def resolution(self) -> float:
        """One count of a rotary encoder, rad (0 for an ideal encoder)."""
        return 2 * np.pi / self.counts_per_rev if self.counts_per_rev else 0.0

    def counts(self, n: int) -> np.ndarray:
        """One count per motor (rad, or m on a linear axis; 0 = ideal), shape (n,)."""
        if not self.counts_per_rev:
            return np.zeros(n)
        linear = np.zeros(n, dtype=bool) if not self.linear else np.asarray(self.linear, dtype=bool)
        return np.where(linear, 1.0 / self.counts_per_m, self.resolution)

    def rng(self) -> np.random.Generator:
        """A fresh noise generator: the encoder's only state."""
        return np.random.default_rng(self.seed)

    def read(self, angle: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Encoder reading (rad) of the true rotor angle (rad); draws the noise from ``rng``."""
        angle = np.asarray(angle, dtype=float)
        draws = rng.standard_normal(angle.shape) if self.noise_counts > 0 and self.counts_per_rev else None
        return self.quantize(angle, draws)

    def quantize(self, angle: np.ndarray, draws: np.ndarray | None) -> np.ndarray:
        """Encoder reading (rad) of the true rotor angle (rad) given standard-normal noise draws
        (one per motor; ignored without noise). The compiled loop computes the same expression."""
        if self.counts_per_rev == 0:
            return np.array(angle, dtype=float)
        step = self.counts(np.size(angle)) if self.linear else self.resolution
        counts = np.asarray(angle) / step
        if self.noise_counts > 0:
            counts = counts + self.noise_counts * draws
        return np.round(counts) * step
