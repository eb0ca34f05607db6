"""Refine a registration on the outlines: the peg's boundary onto the hole's distance field.

Point-to-point ICP on the thinned, filled clouds (:mod:`plugins.estimator.registration`)
finds the basin, but its objective is made of two lattices (both clouds are thinned on
axis-aligned grids) and has ripples: near a lattice-aligned turn it stops up to a few degrees
off, and the rotation of a large or nearly round part rests on few boundary points. Here the
peg's outline (the boundary pixels of its part mask) is pulled onto the zero level of the
hole's signed distance field (from its opening mask, bilinearly interpolated: continuous in
the pose) with a uniform offset (the gel bulges into an opening short of its walls, so the
hole's cut outline lies inside the peg's by about the same distance all round), by
Gauss-Newton on the robust sum of squared distances (Huber, and points farther
than ``REJECT_MM`` left out). Only outline points that land inside the hole's view, away
from its edge, count: the edge of the view is no outline.

Frames: peg-touch sensor frame ``sp``, hole-touch sensor frame ``sh``, mm (see
:mod:`cell.geometry`); the transform maps ``sp`` points onto ``sh`` points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from cell.geometry import SE2, wrap_deg

#: mm an outline point keeps from the edge of the hole's view to count
VIEW_INSET_MM = 0.3
#: Huber scale (mm): residuals beyond it count linearly (a burr, a cut corner)
HUBER_MM = 0.1
#: residuals beyond this (mm) do not count at all: an outline of the peg with no
#: counterpart in the hole's touch (the rim of a plug's cavity over an opening that looks
#: solid at the press depth); ICP has brought every true counterpart well within it
REJECT_MM = 0.3
#: mm, as a radius: an opening at least twice this wide keeps the gel's bulge an even
#: distance short of its walls (the fit's one offset). Narrower (USB-C's 2.7 mm slot, the
#: Lightning receptacle, an RCA socket's 1.1 mm groove) it pinches more at the ends and in
#: the groove than along the walls, and the outline's landing is off by 0.1–0.3 mm
#: (development poses)
WIDE_RADIUS_MM = 1.5


@dataclass(frozen=True)
class DistanceField:
    """Signed distance (mm) to the outline of a mask, negative inside, on its pixel grid."""

    sdf_mm: np.ndarray  # (H, W)
    grad: tuple[np.ndarray, np.ndarray]  # d sdf / dx, d sdf / dy (per mm)
    mm_per_pixel: float

    @classmethod
    def of(cls, mask: np.ndarray, mm_per_pixel: float) -> DistanceField:
        m = mask.astype(np.uint8)
        outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        # the outline lies half a pixel beyond the last set pixel: shift both sides onto it
        sdf = np.where(m > 0, 0.5 - inside, outside - 0.5) * mm_per_pixel
        sdf = ndimage.gaussian_filter(sdf, 0.7)
        gy, gx = np.gradient(sdf, mm_per_pixel)
        return cls(sdf.astype(np.float64), (gx, gy), mm_per_pixel)

    def sample(self, pts_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (N,) and gradient (N, 2) at sensor-frame points (N, 2), bilinear; and
        which points fall inside the view's inset (N,) bool (the others are meaningless)."""
        h, w = self.sdf_mm.shape
        col = pts_mm[:, 0] / self.mm_per_pixel + (w - 1) / 2.0
        row = pts_mm[:, 1] / self.mm_per_pixel + (h - 1) / 2.0
        inset = VIEW_INSET_MM / self.mm_per_pixel
        ok = (col > inset) & (col < w - 1 - inset) & (row > inset) & (row < h - 1 - inset)
        coords = np.vstack([np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)])
        d = ndimage.map_coordinates(self.sdf_mm, coords, order=1)
        gx = ndimage.map_coordinates(self.grad[0], coords, order=1)
        gy = ndimage.map_coordinates(self.grad[1], coords, order=1)
        return d, np.column_stack([gx, gy]), ok


def mostly_wide(opening, radius_mm: float = WIDE_RADIUS_MM, share: float = 0.5) -> bool:
    """Whether at least ``share`` of an opening's area (a shapely geometry, mm) lies in parts
    at least ``2 * radius_mm`` wide (its morphological opening by a disk of that radius):
    where the one-offset outline model holds."""
    area = float(opening.area)
    return area > 0 and float(opening.buffer(-radius_mm).buffer(radius_mm).area) >= share * area


def outline_points(mask: np.ndarray, mm_per_pixel: float, step: int = 1) -> np.ndarray:
    """The outline of a part mask (every ``step``-th boundary pixel of every piece, holes
    included), sensor frame, mm: (N, 2)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    px = np.concatenate([c[::step, 0, :] for c in contours]).astype(np.float64)
    h, w = mask.shape
    return np.column_stack(
        [(px[:, 0] - (w - 1) / 2.0) * mm_per_pixel, (px[:, 1] - (h - 1) / 2.0) * mm_per_pixel]
    )


@dataclass(frozen=True)
class OutlineFit:
    """A refined transform, the robust RMS distance (mm) of the outline points that counted,
    and how many counted."""

    transform: SE2
    rms_mm: float
    points: int


def fit_outline(
    outline_mm: np.ndarray,
    field: DistanceField,
    start: SE2,
    iterations: int = 30,
    min_points: int = 30,
) -> OutlineFit:
    """Gauss-Newton from ``start`` on the Huber-weighted squared distances of the peg's
    outline points (N, 2), mm, to the hole's outline. Returns ``start`` unchanged (with an
    infinite RMS) when fewer than ``min_points`` land in the view."""
    centre = outline_mm.mean(axis=0) if len(outline_mm) else np.zeros(2)
    local = outline_mm - centre  # rotate about the outline's centre: better conditioned
    theta = np.radians(start.theta_deg)
    t = start.apply(centre[None])[0]
    offset = 0.0  # mm the hole's outline lies inside the peg's (solved with the pose)
    rms, used = np.inf, 0
    for _ in range(iterations):
        c, s = np.cos(theta), np.sin(theta)
        rot = np.array([[c, -s], [s, c]])
        moved = local @ rot.T + t
        d, g, ok = field.sample(moved)
        used = int(ok.sum())
        if used < min_points:
            return OutlineFit(start, np.inf, used)
        d, g, q = d[ok] + offset, g[ok], local[ok] @ rot.T
        weight = np.minimum(1.0, HUBER_MM / np.maximum(np.abs(d), 1e-12))
        weight[np.abs(d) > REJECT_MM] = 0.0
        if int((weight > 0).sum()) < min_points:
            return OutlineFit(start, np.inf, int((weight > 0).sum()))
        # d(distance)/d(theta) = g · (dR/dθ p) = g · (−q_y, q_x); d/dt = g
        ones = np.ones(len(d))
        jac = np.column_stack([g[:, 1] * q[:, 0] - g[:, 0] * q[:, 1], g[:, 0], g[:, 1], ones])
        jw = jac * weight[:, None]
        step = np.linalg.lstsq(jw.T @ jac + 1e-9 * np.eye(4), -(jw.T @ d), rcond=None)[0]
        theta += step[0]
        t = t + step[1:3]
        offset += step[3]
        rms = float(np.sqrt(np.sum(weight * d**2) / np.sum(weight > 0)))
        if abs(step[0]) < 1e-6 and np.abs(step[1:3]).max() < 1e-5:
            break
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    shift = t - rot @ centre
    return OutlineFit(SE2(float(shift[0]), float(shift[1]), wrap_deg(np.degrees(theta))), rms, used)


#: mm from the hole's outline within which a placed peg outline point reads its normal (the
#: fit's ``REJECT_MM`` and the bulge's offset)
PINNING_BAND_MM = REJECT_MM + 0.2


def pinning_share(outline_mm: np.ndarray, field: DistanceField, transform: SE2) -> float:
    """How well the hole's outline in view pins the landing of the peg's outline (N, 2), mm,
    placed by ``transform``: the smallest over the largest eigenvalue of the scatter of the
    hole outline's normals where the placed points land (in the view's inset, within
    ``PINNING_BAND_MM`` of it). About 0.3–1 for a whole compact outline; near 0 when all the
    view shows are parallel walls, along which the landing may slide unchecked. NaN when
    fewer than 10 points read a normal."""
    d, g, ok = field.sample(transform.apply(outline_mm))
    g = g[ok & (np.abs(d) < PINNING_BAND_MM)]
    norm = np.linalg.norm(g, axis=1)
    g = g[norm > 1e-6] / norm[norm > 1e-6, None]
    if len(g) < 10:
        return float("nan")
    low, high = np.linalg.eigvalsh(g.T @ g / len(g))
    return float(low / high)
