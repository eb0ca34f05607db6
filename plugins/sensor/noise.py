"""Seeded sensor noise: per-pixel Gaussian noise, per-channel illumination drift, exposure drift."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class NoiseModel:
    """Applied to a uint8 RGB frame; parameters come from the cell config.

    ``pixel_sigma`` is in grey levels (0–255); the drifts are relative standard deviations
    drawn once per frame (illumination per channel, exposure for the whole frame).
    """

    pixel_sigma: float
    illumination_drift: float
    exposure_drift: float
    rng: np.random.Generator

    def apply(self, image: np.ndarray) -> np.ndarray:
        gain = 1.0 + self.rng.normal(0.0, self.illumination_drift, size=3)
        gain *= 1.0 + self.rng.normal(0.0, self.exposure_drift)
        noisy = image.astype(np.float32) * gain
        if self.pixel_sigma > 0:
            noisy += self.rng.normal(0.0, self.pixel_sigma, size=image.shape)
        return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
