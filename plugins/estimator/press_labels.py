"""Ball-press labels: the contact circle found automatically (with a quality score), and
the gradients a labelled circle implies.

The gradients are the sphere's (``h = sqrt(R² − d²)`` over the circle, ``R`` the ball radius
in pixels) inside the contact circle shrunk by ``shrink_px`` (gs_sdk shrinks by 4 px: the rim
is where a hand label is least sure), and zero well beyond it; the ring between is left out.
All positions are image pixels: x = column, y = row; gradients px/px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from plugins.estimator.calibration_folder import CircleLabel

#: gs_sdk's shrink of a labelled radius before its gradients are used (px)
SDK_SHRINK_PX = 4.0
#: pixels beyond the contact circle before the gel counts as flat (the deformation skirt)
FLAT_MARGIN_PX = 35.0
#: below this quality an automatic label goes to a person (0–1, see :func:`detect_circle`)
MIN_AUTO_QUALITY = 0.6


@dataclass(frozen=True)
class Detection:
    """An automatic label and how sure of it the detector is."""

    label: CircleLabel | None
    quality: float
    reason: str = ""


def circle_gradients(
    shape: tuple[int, ...],
    label: CircleLabel,
    ball_radius_px: float,
    shrink_px: float = SDK_SHRINK_PX,
    flat_margin_px: float = FLAT_MARGIN_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(gx, gy, mask)`` for a press labelled ``label``: the sphere's gradients inside the
    shrunk circle, zero beyond ``radius + flat_margin_px``, ``mask`` where either holds."""
    h, w = shape[:2]
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    dx, dy = cols - label.x_px, rows - label.y_px
    d2 = dx**2 + dy**2
    inner_r = min(label.radius_px - shrink_px, ball_radius_px - 1.0)
    inner = d2 < max(inner_r, 0.0) ** 2
    root = np.sqrt(np.clip(ball_radius_px**2 - d2, 1.0, None))
    gx = np.where(inner, -dx / root, 0.0)  # indentation h = sqrt(R² − d²) + const
    gy = np.where(inner, -dy / root, 0.0)
    flat = d2 > (label.radius_px + flat_margin_px) ** 2
    return gx, gy, inner | flat


def _difference(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    diff = np.abs(image.astype(np.float32) - background.astype(np.float32)).sum(axis=2)
    return cv2.GaussianBlur(diff, (5, 5), 0)


def detect_circle(image: np.ndarray, background: np.ndarray) -> Detection:
    """The contact circle of a ball press, found from where the frame differs from the
    background, and a quality in [0, 1]: the least of how round the region is (its area
    against its enclosing circle's), how far it stands above the frame's noise, and how
    much of the circle lies on the image. ``label`` is None where nothing was found."""
    diff = _difference(image, background)
    noise = float(np.median(np.abs(diff - np.median(diff)))) * 1.4826 + 1e-6
    peak = float(diff.max())
    threshold = max(6.0 * noise, 0.25 * peak)
    mask = (diff > threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours or peak < 6.0 * noise:
        return Detection(None, 0.0, f"no contact: peak difference {peak:.0f} at noise {noise:.1f}")
    contour = max(contours, key=cv2.contourArea)
    (cx, cy), r = cv2.minEnclosingCircle(contour)
    if r < 3.0:
        return Detection(None, 0.0, f"contact of {r:.1f} px radius is too small to label")
    roundness = float(cv2.contourArea(contour)) / (np.pi * r * r)
    contrast = min(1.0, (peak / noise) / 30.0)
    h, w = diff.shape
    margin = min(cx, cy, w - 1 - cx, h - 1 - cy)
    on_image = float(np.clip(0.5 + margin / (2.0 * r), 0.0, 1.0))
    quality = float(min(roundness, contrast, on_image))
    scores = (("not round", roundness), ("faint", contrast), ("off the edge", on_image))
    reasons = [name for name, v in scores if v < MIN_AUTO_QUALITY]
    return Detection(CircleLabel(float(cx), float(cy), float(r)), quality, ", ".join(reasons))
