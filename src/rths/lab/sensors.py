"""Converters of the virtual lab: range clipping, quantisation and a white noise floor.

A converter maps a true value ``x`` (SI) to ``q(clip(x + n, ±range))`` with ``n`` white
Gaussian noise of RMS ``noise`` and ``q`` rounding to the least significant bit
``lsb = 2·range / 2**bits``. It reports which samples hit the range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rths.errors import ModelError

__all__ = ["Converter"]


@dataclass(frozen=True)
class Converter:
    """An A/D or D/A converter.

    Parameters
    ----------
    range : float
        Full scale ``±range`` in the channel's SI unit.
    bits : int
        Resolution (8–32).
    noise : float
        RMS of the white noise floor (SI unit of the channel), 0 for none.
    """

    range: float
    bits: int = 16
    noise: float = 0.0

    def __post_init__(self):
        if not np.isfinite(self.range) or self.range <= 0:
            raise ModelError(f"converter range must be positive, got {self.range}", where="range")
        if not 8 <= int(self.bits) <= 32:
            raise ModelError(f"converter bits must be 8..32, got {self.bits}", where="bits")
        if not np.isfinite(self.noise) or self.noise < 0:
            raise ModelError(f"converter noise must be >= 0, got {self.noise}", where="noise")

    @property
    def lsb(self) -> float:
        """Least significant bit (SI unit)."""
        return 2.0 * self.range / 2.0 ** int(self.bits)

    def convert(
        self, x: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Convert ``x``; returns ``(converted, clipped)`` with ``clipped`` a boolean mask.

        Noise is drawn from ``rng`` (required when ``noise > 0``).
        """
        x = np.asarray(x, dtype=float)
        if self.noise > 0:
            if rng is None:
                raise ModelError("a random generator is needed for converter noise")
            x = x + self.noise * rng.standard_normal(x.shape)
        top = self.range - self.lsb
        clipped = (x > top) | (x < -self.range)
        y = np.clip(x, -self.range, top)
        return np.round(y / self.lsb) * self.lsb, clipped
