"""The reversal touch: a keyed round part's hole touched twice, the second turned 180°.

A round part keyed by one small feature (an M12 key, a notch on a circle) has its rotation
fixed by that feature alone: a few pixels of edge beside a circle that says nothing about the
turn. A sensor's reconstruction errs on such an edge in a direction tied to the sensor (its
lights come from fixed sides, its gel and calibration are not isotropic), so one touch can be
several degrees off with full confidence, and touching again the same way repeats the error.
Touched a second time with the sensor turned 180° about its axis, the feature lies on the
other side of the sensor and that error changes sign: the mean of the two estimates cancels
it (the reversal method of metrology). Two estimates that disagree by more than the product's
bar for a wrong estimate (5°, 0.5 mm) mean one of them is wrong, and nothing says which: the
cell touches the hole as a second pair, a quarter turn round from the first (its lights, and
so its error, then fall across the feature the other way), and inserts on that pair's mean if
its two agree. A second pair that disagrees too, or whose turned touch is doubtful, is
refused (``MAX_REVERSAL_PAIRS``).

Whether a part needs it is a property of its drawing (:func:`needs_reversal`): its outline's
*rotational lever*, the mean over its boundary of how far a unit turn moves the boundary along
its normal (``|r × n|`` about the centroid, mm per radian), is below ``LEVER_RATIO`` of its
radius. A regular hexagon has 0.25, a square 0.35, a circle 0; one key on a circle about 0.08.

All pure functions: the cell (:mod:`cell.sequence`) and the benchmarks use them alike.
Frames: a hole-touch sensor frame ``sh`` and the world ``w`` (mm, degrees; see
:mod:`cell.geometry`).
"""

from __future__ import annotations

import numpy as np
from shapely.geometry.base import BaseGeometry

from cell.geometry import SE2, boundary_rings, wrap_deg
from cell.symmetry import Symmetry

#: a part whose rotational lever is below this fraction of its radius has its rotation fixed
#: by a small feature: below a regular 12-gon's 0.13, above one key on a circle's 0.08
LEVER_RATIO = 0.15
#: two touches of the same hole that differ by more than this cannot both be right (the
#: product's bar for a wrong estimate: mm, degrees modulo the part's symmetry)
MAX_DISAGREEMENT_MM = 0.5
MAX_DISAGREEMENT_DEG = 5.0
#: reversal pairs a cycle may touch: the first, and one more, a quarter turn round, when the
#: first pair disagrees (two estimates that differ say one is wrong, not which; a third alone
#: would only outvote one of them with an unconfirmed touch)
MAX_REVERSAL_PAIRS = 2


def rotational_lever_mm(shape: BaseGeometry) -> tuple[float, float]:
    """The shape's rotational lever (mm: the boundary-length mean of ``|r × n|`` about its
    centroid, the normal displacement of the boundary per radian of turn) and its radius
    (mm: the farthest boundary vertex from the centroid)."""
    centre = np.asarray(shape.centroid.coords[0])
    moment = length = radius = 0.0
    for ring in boundary_rings(shape):
        p, q = ring[:-1] - centre, ring[1:] - centre
        seg = q - p
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        ok = seg_len > 0
        p, seg, seg_len = p[ok], seg[ok], seg_len[ok]
        u = seg / seg_len[:, None]
        normal = np.column_stack([u[:, 1], -u[:, 0]])
        # along a segment r × n = a + b·s (s: arc length, b = u × n = ±1): integrate |a + b s|
        a = p[:, 0] * normal[:, 1] - p[:, 1] * normal[:, 0]
        b = u[:, 0] * normal[:, 1] - u[:, 1] * normal[:, 0]
        end = a + b * seg_len
        same_sign = a * end >= 0
        moment += float(
            np.where(
                same_sign,
                np.abs(a + end) / 2.0 * seg_len,
                (a**2 + end**2) / (2.0 * np.abs(b)),
            ).sum()
        )
        length += float(seg_len.sum())
        radius = max(radius, float(np.hypot(p[:, 0], p[:, 1]).max()))
    return (moment / length if length else 0.0), radius


def needs_reversal(shapes: list[BaseGeometry], symmetry: Symmetry) -> bool:
    """Whether a part of these cross-sections (peg outline, hole opening) has its rotation
    fixed by a small feature: not round, and some cross-section's rotational lever below
    ``LEVER_RATIO`` of its radius."""
    if symmetry.round:
        return False
    for shape in shapes:
        lever, radius = rotational_lever_mm(shape)
        if radius > 0 and lever < LEVER_RATIO * radius:
            return True
    return False


def reversal_pose(centre_mm: np.ndarray) -> SE2:
    """Where the reversal touch presses, in the first touch's sensor frame: centred on the
    estimated hole ``centre_mm`` (2,), mm, turned 180° about the sensor's axis."""
    return SE2(float(centre_mm[0]), float(centre_mm[1]), 180.0)


def arbitration_pose(centre_mm: np.ndarray) -> SE2:
    """Where the first touch of the second reversal pair presses, in the last touch's sensor
    frame: centred on that touch's estimated hole ``centre_mm`` (2,), mm, turned a quarter
    turn, so neither of the first pair's sensor directions is repeated."""
    return SE2(float(centre_mm[0]), float(centre_mm[1]), 90.0)


def fuse_placements(
    first: SE2, second: SE2, peg_centre_mm: np.ndarray, symmetry: Symmetry
) -> tuple[SE2, float, float]:
    """The mean of two placements of the peg (each maps peg-touch sensor points into the
    world), taken about the peg's centre ``peg_centre_mm`` (2,) in the peg-touch frame so the
    mean does not depend on where that frame's origin lies; the second's turn is first taken
    to the nearest symmetric turn of the first. Returns the fused placement, and how far apart
    the two put the peg's centre (mm) and its turn (deg, modulo the symmetry)."""
    gap = second.theta_deg - first.theta_deg
    turn = 0.0 if symmetry.round else wrap_deg(gap, symmetry.period_deg)
    theta = first.theta_deg + turn / 2.0
    pc = np.asarray(peg_centre_mm, float)[None]
    c1, c2 = first.apply(pc)[0], second.apply(pc)[0]
    centre = (c1 + c2) / 2.0
    rotated = SE2(0.0, 0.0, theta).apply(pc)[0]
    fused = SE2(float(centre[0] - rotated[0]), float(centre[1] - rotated[1]), wrap_deg(theta))
    return fused, float(np.hypot(*(c2 - c1))), abs(turn)


def disagreement(apart_mm: float, apart_deg: float) -> str:
    """Why two touches of one hole cannot be fused ("" if they can)."""
    if apart_mm > MAX_DISAGREEMENT_MM or apart_deg > MAX_DISAGREEMENT_DEG:
        return (
            f"the reversal touch disagrees with the first by {apart_mm:.2f} mm and "
            f"{apart_deg:.1f}° (more than {MAX_DISAGREEMENT_MM} mm or "
            f"{MAX_DISAGREEMENT_DEG:.0f}°): one of them is wrong"
        )
    return ""
