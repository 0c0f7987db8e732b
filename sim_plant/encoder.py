"""The virtual encoder: position [rad] -> raw counter value, quantised and wrapping."""

from __future__ import annotations

import math
import random


class Encoder:
    """Quantises like a real encoder: floor(q * counts_per_rev / 2 pi + noise).

    The raw value is that count modulo 2**wrap_bits (unsigned), as a counter
    register of that width would hold it. Noise is Gaussian with std
    ``noise_counts`` [counts], from a generator seeded with ``seed``.
    """

    def __init__(
        self, counts_per_rev: int, wrap_bits: int = 32, noise_counts: float = 0.0, seed: int = 0
    ) -> None:
        self.counts_per_count_rad = counts_per_rev / (2.0 * math.pi)
        self.mask = (1 << wrap_bits) - 1
        self.noise_counts = noise_counts
        self._rng = random.Random(seed)

    def counts(self, q_rad: float) -> int:
        """Unwrapped count at q_rad (with noise)."""
        c = q_rad * self.counts_per_count_rad
        if self.noise_counts:
            c += self._rng.gauss(0.0, self.noise_counts)
        return math.floor(c)

    def raw(self, q_rad: float) -> int:
        """What the counter register reads at q_rad."""
        return self.counts(q_rad) & self.mask
