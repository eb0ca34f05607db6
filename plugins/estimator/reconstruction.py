"""Tactile image → gradient map → height map (mm), background subtracted (paper Sec. IV-A)."""

from __future__ import annotations

import threading

import numpy as np

from plugins.estimator.gradient_models import GradientModel
from plugins.estimator.photometric import match_illumination
from plugins.estimator.poisson import PoissonSolver


class Reconstructor:
    """Reconstructs indentation height maps with one gradient model and a cached solver.

    With ``illumination_correction`` (default) each frame is first brought to its
    background's brightness (:func:`plugins.estimator.photometric.match_illumination`).
    """

    def __init__(
        self,
        model: GradientModel,
        illumination_correction: bool = True,
        poisson_border: str = "one-sided",
    ):
        self.model = model
        self.illumination_correction = illumination_correction
        #: the Poisson divergence's border stencil (:data:`plugins.estimator.poisson.BORDERS`)
        self.poisson_border = poisson_border
        self._solvers: dict[tuple[int, int], PoissonSolver] = {}
        self._background_height: dict[int, np.ndarray] = {}
        self._background_lock = threading.Lock()  # one thread computes, the others wait

    def _solver(self, shape: tuple[int, int]) -> PoissonSolver:
        if shape not in self._solvers:
            self._solvers[shape] = PoissonSolver(*shape, border=self.poisson_border)
        return self._solvers[shape]

    def prepare(self, background: np.ndarray) -> np.ndarray:
        """The no-contact frame's height (H, W) in px, reconstructed once and cached (the
        latest background only). Thread-safe: a call while another thread reconstructs the
        same frame waits for its result."""
        key = hash(background.tobytes())
        with self._background_lock:
            if key not in self._background_height:
                solver = self._solver(background.shape[:2])
                self._background_height = {
                    key: solver.solve(*self.model.predict(background, background))
                }
            return self._background_height[key]

    def height_mm(
        self, image: np.ndarray, background: np.ndarray, mm_per_pixel: float
    ) -> np.ndarray:
        """Indentation (H, W) in mm: the frame's height minus the no-contact frame's height."""
        reference = self.prepare(background)
        if self.illumination_correction:
            image = match_illumination(image, background)
        gx, gy = self.model.predict(image, background)
        return (self._solver(image.shape[:2]).solve(gx, gy) - reference) * mm_per_pixel
