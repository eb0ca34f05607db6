"""Height from gradients: the 2-D Poisson equation solved with a DCT (Neumann boundary).

``∇²z = ∂gx/∂x + ∂gy/∂y`` is diagonalised by the type-II DCT under reflecting boundaries,
which is the standard GelSight integration (Yuan et al. 2017; gs_sdk's poisson_dct_neumann).
Gradients are per pixel (px/px); the result is in pixels of height, zero mean.
"""

from __future__ import annotations

import numpy as np
from scipy import fft

#: how the divergence treats the view's border: ``one-sided`` (``g[1] − g[0]``, the stencil
#: the shipped CNN was trained with, :mod:`plugins.estimator.height_loss`) or ``adjoint``
#: (the solver's own, see :func:`divergence`)
BORDERS = ("one-sided", "adjoint")


def _known(border: str) -> str:
    if border not in BORDERS:
        raise ValueError(f"unknown border {border!r}; known: {BORDERS}")
    return border


def divergence(gx: np.ndarray, gy: np.ndarray, border: str = "one-sided") -> np.ndarray:
    """Discrete divergence of a gradient field, shape (H, W): central differences inside.

    At the border, ``adjoint`` is the adjoint of the solver's 5-point Laplacian with
    reflecting (zero-flux) boundaries: the flux of the one pixel pair inside the view, none
    from beyond it, which makes the result the least-squares surface of the gradients.
    ``one-sided`` takes ``g[1] − g[0]`` there, which drops the flux of a gradient lying on
    the border: an opening whose wall the view's edge cuts comes out as a ramp some 0.3 mm
    deep across the opening, and its thresholded hole cloud as a fragment (an RJ45 jack
    4.5 mm off, refused; development poses). The estimator's default (``auto``,
    :func:`plugins.estimator.touch2insert.border_for`) takes ``adjoint`` for an opening
    placed by its outline (of a part that is not round) and ``one-sided`` for a narrow one
    placed by ICP, because with the
    shipped CNN ``adjoint`` loses an RCA socket's ring where it reaches the view's bottom
    edge (the cloud stops short of the edge, so the estimate is not flagged cut, and lands
    0.3–0.4 mm off; development poses and the grid); a CNN retrained on ``adjoint`` lost
    RCA's in-view accuracy instead (README, "Integration at the edge of the view").
    """
    _known(border)
    fx = np.zeros_like(gx)
    fy = np.zeros_like(gy)
    fx[:, 1:-1] = (gx[:, 2:] - gx[:, :-2]) / 2.0
    fy[1:-1, :] = (gy[2:, :] - gy[:-2, :]) / 2.0
    if border == "adjoint":
        fx[:, 0] = (gx[:, 0] + gx[:, 1]) / 2.0
        fx[:, -1] = -(gx[:, -2] + gx[:, -1]) / 2.0
        fy[0, :] = (gy[0, :] + gy[1, :]) / 2.0
        fy[-1, :] = -(gy[-2, :] + gy[-1, :]) / 2.0
    else:
        fx[:, 0] = gx[:, 1] - gx[:, 0]
        fx[:, -1] = gx[:, -1] - gx[:, -2]
        fy[0, :] = gy[1, :] - gy[0, :]
        fy[-1, :] = gy[-1, :] - gy[-2, :]
    return fx + fy


class PoissonSolver:
    """DCT Poisson solver for a fixed image size; the eigenvalue grid is built once."""

    def __init__(self, height: int, width: int, border: str = "one-sided"):
        ky = np.arange(height)[:, None]
        kx = np.arange(width)[None, :]
        denom = (2 * np.cos(np.pi * kx / width) - 2) + (2 * np.cos(np.pi * ky / height) - 2)
        denom[0, 0] = 1.0
        self._denom = denom
        self.shape = (height, width)
        self.border = _known(border)

    def solve(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Integrate gradients (H, W) in px/px into a height map (H, W) in px, zero mean."""
        if gx.shape != self.shape or gy.shape != self.shape:
            raise ValueError(f"gradient maps must be {self.shape}, got {gx.shape}, {gy.shape}")
        f_hat = fft.dctn(divergence(gx, gy, self.border), type=2, norm="ortho", workers=1)
        z_hat = f_hat / self._denom
        z_hat[0, 0] = 0.0
        return fft.idctn(z_hat, type=2, norm="ortho", workers=1)
