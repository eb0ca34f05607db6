"""The registration overlay the operator's page draws on the hole touch's image.

Everything is given in the hole image's pixels (column, row; origin at the top-left pixel's
centre), from the hole-touch sensor frame (mm, x to the right, y down the image, the image
centre at the origin, as the run report draws it):

- ``hole``: the hole's filtered cross-section cloud (blue on the page);
- ``peg``: the peg's cloud moved by the estimate onto the hole (red), as in the paper's Fig. 6;
- ``outline``: the recipe's peg outline placed by the estimate (yellow), one ring per list;
- ``truth``: the same outline placed by the simulator's truth (simulation only, labelled);
- ``estimate``: the estimated pose (x, y in mm, θ in degrees) and its confidence.

Clouds are thinned to at most ``MAX_POINTS`` points so the page's document stays small.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cell.geometry import SE2, boundary_rings

#: the most points of each cloud sent to the page
MAX_POINTS = 300


def _pixels(points_mm: np.ndarray, mm_per_pixel: float, shape: tuple[int, ...]) -> list:
    """Sensor-frame mm → image (column, row), rounded to 0.1 px."""
    h, w = shape[:2]
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    cols = pts[:, 0] / mm_per_pixel + (w - 1) / 2
    rows = pts[:, 1] / mm_per_pixel + (h - 1) / 2
    return np.round(np.stack([cols, rows], axis=1), 1).tolist()


def _thin(points: np.ndarray) -> np.ndarray:
    step = max(1, int(np.ceil(len(points) / MAX_POINTS)))
    return np.asarray(points)[::step]


def hole_image_overlay(record: Any, recipe: Any) -> dict[str, Any] | None:
    """The overlay (module doc) of a cycle's last estimate, or None before one.

    ``record`` is the cycle's :class:`cell.sequence.CycleRecord` (its hole frame, estimate and
    measured ``T_sp_p``); ``recipe`` the connector recipe (the peg outline, mm)."""
    est, hole, T_sp_p = record.estimate, record.hole, record.T_sp_p
    if est is None or hole is None or T_sp_p is None:
        return None
    s, shape = hole.mm_per_pixel, hole.image.shape
    rings = boundary_rings(recipe.peg.outline_polygon())

    def placed(T_sp_sh: SE2) -> list:
        return [_pixels(T_sp_sh.apply(T_sp_p.apply(ring)), s, shape) for ring in rings]

    truth = None
    if record.peg is not None and record.peg.truth is not None and hole.truth is not None:
        T_true = hole.truth.T_s_part @ record.peg.truth.T_s_part.inverse()
        truth = placed(T_true)
    t = est.T_sp_sh
    return {
        "width": int(shape[1]),
        "height": int(shape[0]),
        "hole": _pixels(_thin(est.hole_points_mm), s, shape),
        "peg": _pixels(_thin(t.apply(est.peg_points_mm)) if len(est.peg_points_mm) else [], s,
                       shape),  # fmt: skip
        "outline": placed(t),
        "truth": truth,
        "estimate": {"x_mm": round(float(t.x_mm), 4), "y_mm": round(float(t.y_mm), 4),
                     "theta_deg": round(float(t.theta_deg), 3),
                     "confidence": round(float(est.confidence), 3)},
    }  # fmt: skip
