"""Height maps of the touched surface, built from a recipe, for the tactile simulator.

Convention (Taxim's): millimetres, 0 = the part's contact face, larger = further from the
camera (recessed). The map covers the sensor image: (H, W) pixels of ``mm_per_pixel``, sensor
frame ``s`` as in :mod:`cell.geometry` (origin at the image centre, x right, y down).
Edges are anti-aliased by pixel coverage computed from exact signed distances, so a shape's
position is carried to sub-pixel precision.
"""

from __future__ import annotations

import math

import numpy as np

from cell.geometry import SE2, signed_distance, transform_shape
from cell.recipe import ConnectorRecipe

#: Height (mm) given to "no material": far enough behind the face that the gel never reaches
#: it at the press depths recipes allow (≤ 2 mm).
FAR_MM = 2.5
#: Distances are computed exactly within this band of a shape (covers chamfers ≤ 1.5 mm).
BAND_MM = 1.6


def pixel_grid_mm(height: int, width: int, mm_per_pixel: float) -> np.ndarray:
    """Pixel-centre coordinates in the sensor frame, shape (H*W, 2), mm."""
    rows, cols = np.mgrid[0:height, 0:width]
    x = (cols - (width - 1) / 2.0) * mm_per_pixel
    y = (rows - (height - 1) / 2.0) * mm_per_pixel
    return np.stack([x.ravel(), y.ravel()], axis=1)


def pixel_to_mm(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], mm_per_pixel: float):
    """Pixel (row, col) to sensor-frame (x, y) in mm."""
    h, w = shape
    return (cols - (w - 1) / 2.0) * mm_per_pixel, (rows - (h - 1) / 2.0) * mm_per_pixel


def _blend(sdf: np.ndarray, inside: np.ndarray | float, outside: np.ndarray | float, px: float):
    """Inside value where sdf < 0, outside value where sdf > 0, pixel-coverage blend between."""
    coverage = np.clip(0.5 - sdf / px, 0.0, 1.0)
    return outside + (inside - outside) * coverage


def peg_height_map(
    recipe: ConnectorRecipe, T_s_p: SE2, shape: tuple[int, int], mm_per_pixel: float
) -> np.ndarray:
    """Height map (H, W) in mm of the peg tip placed at ``T_s_p`` in the sensor frame."""
    pts = pixel_grid_mm(*shape, mm_per_pixel)
    peg = recipe.peg
    sdf = signed_distance(transform_shape(peg.outline_polygon(), T_s_p), pts, BAND_MM)
    tip = np.clip(peg.tip_chamfer_mm + sdf, 0.0, None) if peg.tip_chamfer_mm > 0 else 0.0
    h = _blend(sdf, tip, FAR_MM, mm_per_pixel)
    for feat in peg.features:
        f_sdf = signed_distance(transform_shape(feat.to_polygon(), T_s_p), pts, BAND_MM)
        h = _blend(f_sdf, np.maximum(h, min(feat.depth_mm, FAR_MM)), h, mm_per_pixel)
    return np.minimum(h, FAR_MM).reshape(shape).astype(np.float32)


def hole_height_map(
    recipe: ConnectorRecipe, T_s_h: SE2, shape: tuple[int, int], mm_per_pixel: float
) -> np.ndarray:
    """Height map (H, W) in mm of the hole face placed at ``T_s_h`` in the sensor frame."""
    pts = pixel_grid_mm(*shape, mm_per_pixel)
    hole = recipe.hole
    sdf = signed_distance(transform_shape(hole.opening_polygon(), T_s_h), pts, BAND_MM)
    slope = math.tan(math.radians(90.0 - hole.chamfer_angle_deg))
    ramp = np.clip(hole.chamfer_mm - sdf, 0.0, hole.chamfer_mm) * slope  # 0 on the flat face
    h = _blend(sdf, min(hole.depth_mm, FAR_MM), ramp, mm_per_pixel)
    for feat in hole.features:
        f_sdf = signed_distance(transform_shape(feat.to_polygon(), T_s_h), pts, BAND_MM)
        h = _blend(f_sdf, min(feat.depth_mm, FAR_MM), h, mm_per_pixel)
    if hole.face is not None:
        face_sdf = signed_distance(transform_shape(hole.face.to_polygon(), T_s_h), pts, BAND_MM)
        h = _blend(face_sdf, h, FAR_MM, mm_per_pixel)
    return np.minimum(h, FAR_MM).reshape(shape).astype(np.float32)


def part_height_map(recipe, kind: str, T_s_part: SE2, shape, mm_per_pixel: float) -> np.ndarray:
    """Dispatch on ``kind`` ("peg" or "hole")."""
    if kind == "peg":
        return peg_height_map(recipe, T_s_part, shape, mm_per_pixel)
    if kind == "hole":
        return hole_height_map(recipe, T_s_part, shape, mm_per_pixel)
    raise ValueError(f"unknown part kind {kind!r}; expected 'peg' or 'hole'")
