"""Pick between two registrations by measurement, where they disagree.

Registration scores a placement by how much of the peg's cross-section lands on the hole's.
For a part that is nearly, but not, symmetric (one chamfered corner, a key on a circle, a
latch on one side) the true pose and its forbidden turn overlap almost everywhere, and
their scores differ by less than the noise of the whole outline. What tells them apart lies
only where they disagree: the region the best placement fills and its rival leaves empty
(and the other way round). This module measures the hole's touch there alone, at full pixel
resolution:

* ``A`` and ``B`` are the peg's mask (the pixels above the height threshold of the peg touch)
  placed on the hole's pixel grid by each hypothesis;
* ``D_A`` is what ``A`` fills and ``B`` leaves empty, ``D_B`` the converse, both kept only
  ``margin_px`` pixels inside ``A`` (or ``B``) and away from the other (edge blur and the
  hypotheses' sub-pixel disagreement along the common outline are not evidence), and away
  from the edge of the view (where the reconstruction is weakest);
* the hole's *fill* is its flipped height as a fraction of the opening's plateau, in [0, 1]
  (a continuous mask: the gel rounds an opening's sharp corners, and a threshold would turn
  that into missing pixels): it should be high in ``D_A`` and low in ``D_B`` if ``A`` is
  right; the *evidence* is the mean fill of ``D_A`` less that of ``D_B``: +1 for A, −1 for
  B.

Frames: peg-touch sensor frame ``sp`` and hole-touch sensor frame ``sh`` (mm), as in
:mod:`cell.geometry`; a hypothesis maps ``sp`` points onto ``sh`` points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import shapely.affinity
from shapely.geometry.base import BaseGeometry

from cell.geometry import SE2

#: pixels a discriminating pixel keeps from either placement's outline
MARGIN_PX = 2.5
#: mm a discriminating pixel keeps from the edge of the hole touch's view
VIEW_INSET_MM = 0.4
#: the fewest discriminating pixels on each side a two-sided decision rests on (about
#: 0.014 mm² at the GelSight Mini's 0.059 mm/px): both sides must show the contrast, a
#: filled region where one placement says so and an empty one where the other does, which
#: noise does not fake. A 1.1 mm chamfer leaves 4–13 pixels once the margins are kept;
#: every two-sided verdict with fewer than 10 on development poses (seeds 77, 78) and
#: evidence beyond DECISIVE was right (13 of 13).
MIN_PIXELS = 4
#: the fewest discriminating pixels a one-sided decision rests on (about 0.1 mm²)
MIN_PIXELS_ONE_SIDED = 30
#: the evidence a decision needs: with both sides measured, the disagreement's fill must
#: differ by a fifth of the plateau (the gel rounds an opening's sharp corners and fills
#: them to a third or half of the plateau, but an empty region stays empty); with one side
#: only (the other out of view), by 0.4. Chosen on development poses (seeds 77, 78).
DECISIVE = 0.2
DECISIVE_ONE_SIDED = 0.4


@dataclass(frozen=True)
class Verdict:
    """The outcome of :func:`compare`: ``evidence`` in [−1, 1] (+: the first hypothesis),
    the discriminating pixels measured, and where the two disagree (the centroid of the
    disagreement in the hole-touch frame, mm, measured or not; None if they do not)."""

    evidence: float
    pixels: tuple[int, int]
    where_mm: np.ndarray | None

    @property
    def decided(self) -> bool:
        n_a, n_b = self.pixels
        if min(n_a, n_b) >= MIN_PIXELS:
            return abs(self.evidence) >= DECISIVE
        return max(n_a, n_b) >= MIN_PIXELS_ONE_SIDED and abs(self.evidence) >= DECISIVE_ONE_SIDED

    @property
    def first_wins(self) -> bool:
        return self.decided and self.evidence > 0


def _pixel_centres(shape: tuple[int, int], mm_per_pixel: float) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    return (
        (np.arange(w) - (w - 1) / 2.0) * mm_per_pixel,
        (np.arange(h) - (h - 1) / 2.0) * mm_per_pixel,
    )


def _sample(mask: np.ndarray, mm_per_pixel: float, pts_mm: np.ndarray) -> np.ndarray:
    """``mask`` (H, W) at sensor-frame points (N, 2), mm, nearest pixel; False off the image."""
    h, w = mask.shape
    col = np.rint(pts_mm[:, 0] / mm_per_pixel + (w - 1) / 2.0).astype(np.int64)
    row = np.rint(pts_mm[:, 1] / mm_per_pixel + (h - 1) / 2.0).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(len(pts_mm), bool)
    out[inside] = mask[row[inside], col[inside]]
    return out


def _depth_px(mask: np.ndarray) -> np.ndarray:
    """Distance (px) of each set pixel to the nearest unset one (0 where unset)."""
    return cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def disagreement_points(peg_points: np.ndarray, a: SE2, b: SE2, apart_mm: float) -> np.ndarray:
    """The peg points (M, 2), hole-touch frame mm, that either hypothesis places more than
    ``apart_mm`` from any point of the other placement: where the two disagree."""
    from scipy.spatial import cKDTree

    pa, pb = a.apply(peg_points), b.apply(peg_points)
    da, _ = cKDTree(pb).query(pa, distance_upper_bound=apart_mm)
    db, _ = cKDTree(pa).query(pb, distance_upper_bound=apart_mm)
    return np.concatenate([pa[~np.isfinite(da)], pb[~np.isfinite(db)]])


def disagreement_mm(peg_points: np.ndarray, a: SE2, b: SE2, apart_mm: float) -> np.ndarray | None:
    """Centroid (2,), hole-touch frame mm, of :func:`disagreement_points`; None if there are
    none."""
    apart = disagreement_points(peg_points, a, b, apart_mm)
    return apart.mean(axis=0) if len(apart) else None


def compare(
    peg_mask: np.ndarray,
    peg_mm_per_pixel: float,
    hole_fill: np.ndarray,
    hole_mm_per_pixel: float,
    a: SE2,
    b: SE2,
    peg_points: np.ndarray,
    margin_px: float = MARGIN_PX,
    ramp_mm: float = 0.0,
) -> Verdict:
    """Measure the hole's touch where hypotheses ``a`` and ``b`` disagree (module doc).

    ``peg_mask`` (H, W) is the peg touch's part mask, ``hole_fill`` (H, W) the hole touch's
    opening fill in [0, 1], each on its own pixel grid; ``peg_points`` (N, 2), mm, the peg
    cloud, used to find the region of interest and where the two disagree. ``ramp_mm`` is
    the hole's lead-in chamfer width: the housing face slopes into the opening over it, so a
    discriminating pixel keeps that much more from the other placement's outline (a chamfer
    next to an empty corner is not a filled corner).
    """
    where = disagreement_mm(peg_points, a, b, 2.0 * margin_px * hole_mm_per_pixel)
    placed = np.concatenate([a.apply(peg_points), b.apply(peg_points)])
    xs, ys = _pixel_centres(hole_fill.shape, hole_mm_per_pixel)
    pad = 4 * margin_px * hole_mm_per_pixel
    cols = np.nonzero((xs >= placed[:, 0].min() - pad) & (xs <= placed[:, 0].max() + pad))[0]
    rows = np.nonzero((ys >= placed[:, 1].min() - pad) & (ys <= placed[:, 1].max() + pad))[0]
    inset = VIEW_INSET_MM
    cols = cols[(xs[cols] > xs[0] + inset) & (xs[cols] < xs[-1] - inset)]
    rows = rows[(ys[rows] > ys[0] + inset) & (ys[rows] < ys[-1] - inset)]
    if len(cols) == 0 or len(rows) == 0:
        return Verdict(0.0, (0, 0), where)
    gx, gy = np.meshgrid(xs[cols], ys[rows])
    q = np.column_stack([gx.ravel(), gy.ravel()])  # hole-frame pixel centres in the ROI
    shape = gx.shape
    in_a = _sample(peg_mask, peg_mm_per_pixel, a.inverse().apply(q)).reshape(shape)
    in_b = _sample(peg_mask, peg_mm_per_pixel, b.inverse().apply(q)).reshape(shape)
    hole = hole_fill[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    apart_px = margin_px + ramp_mm / hole_mm_per_pixel
    only_a = (_depth_px(in_a) > margin_px) & (_depth_px(~in_b) > apart_px)
    only_b = (_depth_px(in_b) > margin_px) & (_depth_px(~in_a) > apart_px)
    n_a, n_b = int(only_a.sum()), int(only_b.sum())
    if n_a + n_b == 0:
        return Verdict(0.0, (0, 0), where)
    fill_a = float(hole[only_a].mean()) if n_a else None
    fill_b = float(hole[only_b].mean()) if n_b else None
    if fill_a is not None and fill_b is not None:
        evidence = fill_a - fill_b
    elif fill_a is not None:
        evidence = 2.0 * fill_a - 1.0
    else:
        evidence = 1.0 - 2.0 * fill_b
    return Verdict(float(evidence), (n_a, n_b), where)


def turn_measurable(
    shape: BaseGeometry,
    turn_deg: float,
    mm_per_pixel: float,
    ramp_mm: float = 0.0,
    margin_px: float = MARGIN_PX,
) -> bool:
    """Whether :func:`compare` could decide between a drawing's cross-section ``shape`` (mm)
    and the same turned by ``turn_deg`` about its origin, on a hole touch of
    ``mm_per_pixel`` with the whole disagreement in view: whether what one covers and the
    other leaves empty, kept ``margin_px`` inside its own outline and ``margin_px`` plus
    ``ramp_mm`` away from the other's, holds the pixels a decision rests on. A hexagon turned
    30° differs only in corners too thin for that; an RJ45's latch turned half round does
    not."""
    turned = shapely.affinity.rotate(shape, turn_deg, origin=(0.0, 0.0))
    inside, apart = margin_px * mm_per_pixel, margin_px * mm_per_pixel + ramp_mm
    pixel = mm_per_pixel**2
    n_a = shape.buffer(-inside).difference(turned.buffer(apart)).area / pixel
    n_b = turned.buffer(-inside).difference(shape.buffer(apart)).area / pixel
    return min(n_a, n_b) >= MIN_PIXELS or max(n_a, n_b) >= MIN_PIXELS_ONE_SIDED


@dataclass(frozen=True)
class Decision:
    """The outcome of :func:`tournament`: the placement that won every comparison it could
    decide; the first rival it could not rule out (None: all decided), and where that one
    disagrees with the winner (hole-touch frame, mm); the weakest decisive evidence (signed
    for the winner) or the undecided comparison's."""

    winner: SE2
    undecided: SE2 | None
    where_mm: np.ndarray | None
    evidence: float | None


def tournament(best: SE2, rivals: list[SE2], measure, same=None) -> Decision:
    """Compare ``best`` with each rival in turn by ``measure(a, b) -> Verdict``; the winner of
    each comparison meets the next rival. Stops at the first comparison that is undecided.
    A rival that ``same(winner, rival)`` says places the part as the current winner does is
    passed over: once a rival has won, the other starts that converged onto it are no
    contest (measured, they disagree nowhere and would read as undecided)."""
    winner, weakest = best, None
    for rival in rivals:
        if same is not None and same(winner, rival):
            continue
        verdict = measure(winner, rival)
        if not verdict.decided:
            return Decision(winner, rival, verdict.where_mm, verdict.evidence)
        strength = abs(verdict.evidence)
        weakest = strength if weakest is None else min(weakest, strength)
        if not verdict.first_wins:
            winner = rival
    return Decision(winner, None, None, weakest)


def retouch_centre(
    hole_centre_mm: np.ndarray,
    where_mm: np.ndarray,
    view_mm: tuple[float, float, float, float],
    inset_mm: float = 2.5,
) -> np.ndarray:
    """Where a re-touch should centre the sensor (hole-touch frame, mm): on the estimated hole
    centre, moved towards the disagreement just enough that it lies ``inset_mm`` inside the
    view (the deciding feature in view, as much of the opening as can be with it)."""
    xmin, xmax, ymin, ymax = view_mm
    half = np.array([(xmax - xmin) / 2.0, (ymax - ymin) / 2.0]) - inset_mm
    centre = np.asarray(hole_centre_mm, float).copy()
    off = np.asarray(where_mm, float) - centre
    over = np.abs(off) > half
    centre[over] = where_mm[over] - np.sign(off[over]) * half[over]
    return centre
