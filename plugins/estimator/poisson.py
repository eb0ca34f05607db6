"""Height from gradients: the 2-D Poisson equation solved with a DCT (Neumann boundary).

``∇²z = ∂gx/∂x + ∂gy/∂y`` is diagonalised by the type-II DCT under reflecting boundaries,
which is the standard GelSight integration (Yuan et al. 2017; gs_sdk's poisson_dct_neumann).
Gradients are per pixel (px/px); the result is in pixels of height, zero mean.
"""

from __future__ import annotations

import numpy as np
from scipy import fft


def divergence(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Discrete divergence of a gradient field, shape (H, W), consistent with the solver.

    The solver's Laplacian is the 5-point one with reflecting (zero-flux) boundaries, so
    this is its adjoint difference of the gradients taken between neighbouring pixels (the
    mean of the two): the central difference inside, and at the border the flux of the one
    pixel pair inside the view, none from beyond it. That is the least-squares surface of
    the gradients. The border's one-sided difference it replaces (``g[1] − g[0]``) dropped
    the flux of a wall lying at the edge of the view: an opening whose wall the edge cuts
    came out as a ramp some 0.3 mm deep across the opening, and the thresholded hole cloud as
    a fragment of it (an RJ45 jack 4.5 mm off; development poses).
    """
    fx = np.zeros_like(gx)
    fy = np.zeros_like(gy)
    fx[:, 1:-1] = (gx[:, 2:] - gx[:, :-2]) / 2.0
    fy[1:-1, :] = (gy[2:, :] - gy[:-2, :]) / 2.0
    fx[:, 0] = (gx[:, 0] + gx[:, 1]) / 2.0
    fx[:, -1] = -(gx[:, -2] + gx[:, -1]) / 2.0
    fy[0, :] = (gy[0, :] + gy[1, :]) / 2.0
    fy[-1, :] = -(gy[-2, :] + gy[-1, :]) / 2.0
    return fx + fy


class PoissonSolver:
    """DCT Poisson solver for a fixed image size; the eigenvalue grid is built once."""

    def __init__(self, height: int, width: int):
        ky = np.arange(height)[:, None]
        kx = np.arange(width)[None, :]
        denom = (2 * np.cos(np.pi * kx / width) - 2) + (2 * np.cos(np.pi * ky / height) - 2)
        denom[0, 0] = 1.0
        self._denom = denom
        self.shape = (height, width)

    def solve(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Integrate gradients (H, W) in px/px into a height map (H, W) in px, zero mean."""
        if gx.shape != self.shape or gy.shape != self.shape:
            raise ValueError(f"gradient maps must be {self.shape}, got {gx.shape}, {gy.shape}")
        f_hat = fft.dctn(divergence(gx, gy), type=2, norm="ortho", workers=1)
        z_hat = f_hat / self._denom
        z_hat[0, 0] = 0.0
        return fft.idctn(z_hat, type=2, norm="ortho", workers=1)
