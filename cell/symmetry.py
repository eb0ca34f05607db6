"""Rotational symmetry of a connector, computed from its drawing.

A part's cross-sections (peg outline and features, hole opening and features) are drawn in the
part frame, origin on the insertion axis. The part has rotational symmetry of order ``n`` when
every one of them, turned by ``360 / n`` degrees about that axis, lands on itself within a
tolerance tied to the fit: an asymmetry smaller than half the clearance cannot tell a turned
peg from a straight one, in the estimate or in the hole. ``round`` is invariance under any turn.

Units: millimetres and degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry.base import BaseGeometry

#: the highest finite order looked for (a 24-fold part is a 15° gear; finer is "round")
MAX_ORDER = 24
#: turns that no finite order up to MAX_ORDER maps onto itself, with the ones it does: a shape
#: invariant under all of them is round
_ROUND_PROBES_DEG = (7.3, 31.7, 77.9, 143.3)
#: the tolerance never drops below the polygon approximation of arcs (mm)
MIN_TOLERANCE_MM = 0.004
#: a near twin is looked for among the multiples of 360/m for these m (half, third, quarter
#: and sixth turns: the near symmetries of connector outlines)
NEAR_TWIN_ORDERS = (2, 3, 4, 6)
#: a turn within this (deg) of one the part allows is that turn, not a near twin (the twin
#: test's tolerance)
TWIN_DEG = 5.0


@dataclass(frozen=True)
class Symmetry:
    """Rotational symmetry of a part: ``order`` turns of ``360 / order`` degrees map it onto
    itself; ``order == 0`` is round (every turn does). ``order == 1`` is no symmetry."""

    order: int

    @property
    def round(self) -> bool:
        return self.order == 0

    @property
    def period_deg(self) -> float:
        """Smallest turn (deg) that maps the part onto itself; 0 for a round part."""
        return 0.0 if self.round else 360.0 / self.order

    def label(self) -> str:
        """``round``, ``none`` or the period, e.g. ``180°`` (what a user reads)."""
        if self.round:
            return "round"
        return "none" if self.order == 1 else f"{self.period_deg:g}° (order {self.order})"

    def as_recipe_value(self) -> int | str:
        """The value of a recipe's ``symmetry_deg`` that declares this symmetry."""
        if self.round:
            return 360
        return "none" if self.order == 1 else int(round(self.period_deg))

    def residual_deg(self, angle_deg: float) -> float:
        """How far (deg, ≥ 0) a turn is from one the part allows: 0 for a round part."""
        if self.round:
            return 0.0
        period = self.period_deg
        return abs((angle_deg + period / 2.0) % period - period / 2.0)

    @classmethod
    def from_recipe_value(cls, value: int | str) -> Symmetry:
        """From a recipe's ``symmetry_deg``: 360 or ``round``, ``none``, or a period (deg)
        that divides 360."""
        if value in (360, "round"):
            return cls(0)
        if value == "none":
            return cls(1)
        period = float(value)
        order = 360.0 / period
        if period <= 0 or abs(order - round(order)) > 1e-9:
            raise ValueError(f"symmetry period {value}° does not divide 360°")
        return cls(int(round(order)))


#: boundaries are compared at points this far apart at most (mm)
_SAMPLE_MM = 0.1


def _boundary_points(shape: BaseGeometry) -> np.ndarray:
    """Points along the boundary of ``shape``, at most ``_SAMPLE_MM`` apart: (N, 2), mm."""
    dense = shapely.segmentize(shape.boundary, _SAMPLE_MM)
    return shapely.get_coordinates(dense)


def turned_distance_mm(shape: BaseGeometry, angle_deg: float) -> float:
    """The (sampled) Hausdorff distance (mm) between ``shape``'s boundary and the boundary
    turned by ``angle_deg`` about the origin: how far the turned shape is from landing on
    itself. Turning is exact on the points, so one sample of the boundary serves both ways."""
    pts = _boundary_points(shape)
    a = np.radians(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    boundary = shape.boundary
    turned_pts = pts @ rot.T  # the boundary turned
    back_pts = pts @ rot  # the boundary turned back: its distance to the boundary is the
    # distance of the boundary to the turned boundary
    d1 = shapely.distance(boundary, shapely.points(turned_pts))
    d2 = shapely.distance(boundary, shapely.points(back_pts))
    return float(max(d1.max(), d2.max()))


def invariant(layers: list[BaseGeometry], angle_deg: float, tol_mm: float) -> bool:
    """Whether every layer lands on itself (within ``tol_mm``) when turned by ``angle_deg``."""
    return all(turned_distance_mm(layer, angle_deg) <= tol_mm for layer in layers)


def symmetry_of(layers: list[BaseGeometry], tol_mm: float) -> Symmetry:
    """The rotational symmetry shared by all ``layers`` (cross-sections in one part frame)."""
    tol_mm = max(tol_mm, MIN_TOLERANCE_MM)
    if all(invariant(layers, a, tol_mm) for a in _ROUND_PROBES_DEG):
        return Symmetry(0)
    for order in range(MAX_ORDER, 1, -1):
        if invariant(layers, 360.0 / order, tol_mm):
            return Symmetry(order)
    return Symmetry(1)


def feature_layers(features) -> list[BaseGeometry]:
    """One layer per kind of feature (kind, depth): features of one kind may swap places under
    a turn (two equal pins), features of different kinds may not."""
    groups: dict[tuple[str, float], list[BaseGeometry]] = {}
    for feat in features:
        groups.setdefault((feat.kind, round(feat.depth_mm, 3)), []).append(feat.to_polygon())
    return [reduce(lambda a, b: a.union(b), shapes) for shapes in groups.values()]


def tolerance_for_clearance(clearance_mm: float) -> float:
    """The symmetry tolerance (mm) for a fit with this radial clearance: half of it."""
    if not math.isfinite(clearance_mm):
        return MIN_TOLERANCE_MM
    return max(MIN_TOLERANCE_MM, 0.5 * clearance_mm)


def overlap_deficit(shape: BaseGeometry, angle_deg: float) -> float:
    """The fraction of ``shape``'s area that a turn of ``angle_deg`` about the origin moves
    off itself (0: the turn maps it onto itself): what a placement turned by ``angle_deg``
    from the true one loses of a perfect registration's inlier ratio."""
    turned = shapely.affinity.rotate(shape, angle_deg, origin=(0.0, 0.0))
    return float(1.0 - shape.intersection(turned).area / shape.area)


def near_twin_turns(
    shapes: list[BaseGeometry], symmetry: Symmetry, max_deficit: float
) -> tuple[float, ...]:
    """The turns (deg, in (−180, 180]) under which the part nearly repeats but that its
    ``symmetry`` does not allow: multiples of 360/m (m in ``NEAR_TWIN_ORDERS``) more than
    ``TWIN_DEG`` from an allowed turn, under which every one of ``shapes`` (the outlines a
    touch sees) keeps all but ``max_deficit`` of its area (:func:`overlap_deficit`). The
    half turn of an RJ45 (its latch notch), of an HDMI or USB-B (chamfered corners) is one;
    a round part has none."""
    if symmetry.round:
        return ()
    turns = set()
    for m in NEAR_TWIN_ORDERS:
        for k in range(1, m):
            # wrapped to (−180, 180] by hand: cell.geometry (wrap_deg) imports this module
            wrapped = (k * 360.0 / m + 180.0) % 360.0 - 180.0
            turns.add(round(180.0 if wrapped == -180.0 else wrapped, 6))
    return tuple(
        t
        for t in sorted(turns)
        if symmetry.residual_deg(t) > TWIN_DEG
        and all(overlap_deficit(shape, t) <= max_deficit for shape in shapes)
    )
