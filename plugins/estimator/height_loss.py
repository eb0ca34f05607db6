"""Differentiable Poisson integration, for training gradient models on the height they give.

The same discretisation as :class:`plugins.estimator.poisson.PoissonSolver` with its default
(``one-sided``) border: the divergence of :func:`plugins.estimator.poisson.divergence`, and a
Neumann boundary by way of the type-II DCT. Here the DCT is taken as the FFT of the
half-sample mirrored array (2H × 2W), because torch has no DCT. The eigenvalues
``2 cos(π k / N) − 2`` are the same.

A per-pixel gradient loss barely notices a wall that is 40 % too shallow: it is a few pixels
wide. The integrated height notices it everywhere past the wall, and heights are what the
estimator thresholds.
"""

from __future__ import annotations

import math

import torch


def divergence(g: torch.Tensor) -> torch.Tensor:
    """Divergence of gradients ``g`` (N, 2, H, W) in px/px → (N, H, W), as poisson.py's
    default (one-sided) border."""
    gx, gy = g[:, 0], g[:, 1]
    fx = torch.cat(
        [
            gx[:, :, 1:2] - gx[:, :, 0:1],
            (gx[:, :, 2:] - gx[:, :, :-2]) / 2.0,
            gx[:, :, -1:] - gx[:, :, -2:-1],
        ],
        dim=2,
    )
    fy = torch.cat(
        [
            gy[:, 1:2] - gy[:, 0:1],
            (gy[:, 2:] - gy[:, :-2]) / 2.0,
            gy[:, -1:] - gy[:, -2:-1],
        ],
        dim=1,
    )
    return fx + fy


def integrate(g: torch.Tensor) -> torch.Tensor:
    """Heights (N, H, W) in px, zero mean, integrated from gradients (N, 2, H, W)."""
    f = divergence(g)
    _, h, w = f.shape
    ext = torch.cat([f, f.flip(1)], dim=1)
    ext = torch.cat([ext, ext.flip(2)], dim=2)  # half-sample mirror: the DCT-II's extension
    ky = torch.arange(2 * h, dtype=f.dtype)[:, None]
    kx = torch.arange(2 * w, dtype=f.dtype)[None, :]
    denom = (2 * torch.cos(math.pi * kx / w) - 2) + (2 * torch.cos(math.pi * ky / h) - 2)
    denom[0, 0] = 1.0
    z_hat = torch.fft.fft2(ext) / denom
    z_hat[:, 0, 0] = 0.0
    return torch.fft.ifft2(z_hat).real[:, :h, :w]


def height_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference (px) of the heights two gradient fields integrate to."""
    return integrate(pred - target).abs().mean()
