"""Planar poses and connector cross-sections.

Conventions: millimetres and degrees at every boundary, radians only inside functions.
``T_a_b`` is the pose of frame ``b`` expressed in frame ``a``. The sensor image frame ``s``
has its origin at the image centre, x along image columns (right), y along image rows (down);
z points from the camera towards the touched object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.affinity import rotate, translate
from shapely.geometry import MultiPolygon, Point, Polygon, box
from shapely.geometry.base import BaseGeometry

from cell.symmetry import Symmetry

#: Segments per quarter circle when arcs are turned into polygons.
ARC_RESOLUTION = 32


@dataclass(frozen=True)
class SE2:
    """A rigid planar transform: rotation by ``theta_deg`` then translation ``(x_mm, y_mm)``."""

    x_mm: float = 0.0
    y_mm: float = 0.0
    theta_deg: float = 0.0

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> SE2:
        """Build from a homogeneous 3×3 matrix (translation in mm)."""
        theta = math.degrees(math.atan2(matrix[1, 0], matrix[0, 0]))
        return cls(float(matrix[0, 2]), float(matrix[1, 2]), theta)

    def as_matrix(self) -> np.ndarray:
        """Homogeneous 3×3 matrix, shape (3, 3)."""
        c, s = math.cos(math.radians(self.theta_deg)), math.sin(math.radians(self.theta_deg))
        return np.array([[c, -s, self.x_mm], [s, c, self.y_mm], [0.0, 0.0, 1.0]])

    def __matmul__(self, other: SE2) -> SE2:
        """Compose: ``T_a_c = T_a_b @ T_b_c``."""
        return SE2.from_matrix(self.as_matrix() @ other.as_matrix())

    def inverse(self) -> SE2:
        """The inverse transform: ``T_b_a`` from ``T_a_b``."""
        return SE2.from_matrix(np.linalg.inv(self.as_matrix()))

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """Map points of shape (N, 2) in frame b to frame a; returns shape (N, 2)."""
        m = self.as_matrix()
        return np.asarray(points_mm, float) @ m[:2, :2].T + m[:2, 2]

    def normalized(self) -> SE2:
        """The same pose with theta wrapped to (-180, 180]."""
        return SE2(self.x_mm, self.y_mm, wrap_deg(self.theta_deg))

    def as_dict(self) -> dict[str, float]:
        return {"x_mm": self.x_mm, "y_mm": self.y_mm, "theta_deg": self.theta_deg}


def wrap_deg(angle_deg: float, period_deg: float = 360.0) -> float:
    """Wrap an angle to (-period/2, period/2]."""
    half = period_deg / 2.0
    wrapped = (angle_deg + half) % period_deg - half
    return half if wrapped == -half else wrapped


def pose_error(estimate: SE2, truth: SE2, symmetry: Symmetry) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) error, modulo the part's rotational symmetry
    (a round part's rotation is not estimated: reported as 0)."""
    trans = math.hypot(estimate.x_mm - truth.x_mm, estimate.y_mm - truth.y_mm)
    return trans, symmetry.residual_deg(estimate.theta_deg - truth.theta_deg)


def ee_target(T_w_sh: SE2, T_sp_sh_estimate: SE2, T_sp_p: SE2, T_p_ee: SE2) -> tuple[SE2, SE2]:
    """The paper's Eq. 1, written for a sensor that touches peg and hole separately.

    Parameters
    ----------
    T_w_sh : pose of the sensor during the hole touch, in the world.
    T_sp_sh_estimate : the estimate; maps peg cross-section points in the peg-touch sensor
        frame onto hole points in the hole-touch sensor frame.
    T_sp_p : pose of the peg in the sensor frame during the peg touch.
    T_p_ee : pose of the end effector in the peg frame (from the jig).

    Returns
    -------
    (T_w_h, T_w_ee) : the estimated hole pose and the end-effector pose that puts the peg on it.
    """
    T_w_h = T_w_sh @ T_sp_sh_estimate @ T_sp_p
    return T_w_h, T_w_h @ T_p_ee


# ---------------------------------------------------------------- cross-section shapes


def circle(diameter_mm: float) -> Polygon:
    """A circle centred on the origin."""
    return Point(0.0, 0.0).buffer(diameter_mm / 2.0, quad_segs=ARC_RESOLUTION)


def rectangle(width_mm: float, height_mm: float) -> Polygon:
    """A rectangle centred on the origin, width along x."""
    return box(-width_mm / 2, -height_mm / 2, width_mm / 2, height_mm / 2)


def rounded_rectangle(width_mm: float, height_mm: float, corner_radius_mm: float) -> Polygon:
    """A rectangle with rounded corners; ``corner_radius = height / 2`` gives a stadium."""
    r = min(corner_radius_mm, width_mm / 2, height_mm / 2)
    if r <= 0:
        return rectangle(width_mm, height_mm)
    core = rectangle(width_mm - 2 * r, height_mm - 2 * r)
    if core.area == 0:  # degenerate core (circle or stadium): buffer a line or point
        half = (width_mm - height_mm) / 2 if width_mm >= height_mm else 0.0
        halfy = (height_mm - width_mm) / 2 if height_mm > width_mm else 0.0
        core = shapely.LineString([(-half, -halfy), (half, halfy)])
        if half == 0 and halfy == 0:
            core = Point(0.0, 0.0)
    return core.buffer(r, quad_segs=ARC_RESOLUTION)


def polygon(
    points_mm: list[tuple[float, float]], holes_mm: list[list[tuple[float, float]]] = ()
) -> Polygon:
    """A simple polygon from its vertices (mm), with optional holes (lists of vertices)."""
    return Polygon(points_mm, [list(h) for h in holes_mm])


def areal(shape: BaseGeometry) -> BaseGeometry:
    """The areal part of a shape (a Polygon or MultiPolygon): boolean operations may leave
    lines or points where pieces touch; they carry no area and are dropped."""
    if isinstance(shape, MultiPolygon) and len(shape.geoms) == 1:
        return shape.geoms[0]
    if isinstance(shape, Polygon | MultiPolygon):
        return shape
    parts = [g for g in getattr(shape, "geoms", []) if isinstance(g, Polygon | MultiPolygon)]
    return shapely.union_all(parts) if parts else Polygon()


def boundary_rings(shape: BaseGeometry) -> list[np.ndarray]:
    """The closed rings of a shape's boundary, outer and inner of every piece: each (N, 2),
    mm, its first vertex repeated last."""
    pieces = shape.geoms if hasattr(shape, "geoms") else [shape]
    return [np.asarray(r.coords) for p in pieces for r in (p.exterior, *p.interiors)]


def boundary_vertices(shape: BaseGeometry) -> np.ndarray:
    """Every vertex of a shape's boundary, outer and inner rings of every piece: (N, 2), mm."""
    return np.concatenate([ring[:-1] for ring in boundary_rings(shape)])


def place(shape: BaseGeometry, center_mm: tuple[float, float], angle_deg: float) -> BaseGeometry:
    """Rotate a shape about the origin by ``angle_deg`` and move it to ``center_mm``."""
    return translate(rotate(shape, angle_deg, origin=(0, 0)), center_mm[0], center_mm[1])


def transform_shape(shape: BaseGeometry, pose: SE2) -> BaseGeometry:
    """Express a shape given in frame b in frame a, using ``pose = T_a_b``."""
    return place(shape, (pose.x_mm, pose.y_mm), pose.theta_deg)


#: points per shapely call in :func:`signed_distance` (each call holds the GIL a few ms)
POINTS_PER_CHUNK = 4096


def signed_distance(
    shape: BaseGeometry, points_mm: np.ndarray, band_mm: float | None = None
) -> np.ndarray:
    """Signed distance (mm) of points (N, 2) to the boundary of ``shape``: negative inside.

    With ``band_mm``, points farther than that outside the shape's bounding box are only
    reported as ``band_mm + 1`` (exact distances are computed near the shape alone).
    """
    out = np.empty(len(points_mm))
    near = np.ones(len(points_mm), bool)
    if band_mm is not None:
        minx, miny, maxx, maxy = shape.bounds
        x, y = points_mm[:, 0], points_mm[:, 1]
        near = (x >= minx - band_mm) & (x <= maxx + band_mm) & (y >= miny - band_mm)
        near &= y <= maxy + band_mm
        out[~near] = band_mm + 1.0
    p = points_mm[near]
    boundary = shape.boundary
    # in chunks: creating the points holds the GIL (about 0.1 s for a whole tactile image),
    # which would starve device threads (the gripper's keepalive); the distance releases it
    dist = np.concatenate(
        [np.empty(0)]
        + [
            shapely.distance(boundary, shapely.points(c[:, 0], c[:, 1]))
            for c in np.array_split(p, max(1, len(p) // POINTS_PER_CHUNK))
        ]
    )
    inside = shapely.contains_xy(shape, p[:, 0], p[:, 1])
    out[near] = np.where(inside, -dist, dist)
    return out
