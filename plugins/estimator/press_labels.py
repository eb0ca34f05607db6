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
from scipy.ndimage import map_coordinates

from plugins.estimator.calibration_folder import CircleLabel

#: gs_sdk's shrink of a labelled radius before its gradients are used (px)
SDK_SHRINK_PX = 4.0
#: pixels beyond the contact circle before the gel counts as flat (the deformation skirt)
FLAT_MARGIN_PX = 35.0
#: below this quality an automatic label goes to a person (0–1, see :func:`detect_circle`)
MIN_AUTO_QUALITY = 0.5
#: the angle between the rays that find the contact's ring (degrees)
RAY_STEP_DEG = 4.0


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
    return cv2.GaussianBlur(diff, (7, 7), 0)


def fit_circle(points: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle (x, y, r) through points (N, 2) (the algebraic fit)."""
    a = np.c_[2.0 * points, np.ones(len(points))]
    b = (points**2).sum(axis=1)
    sol = np.linalg.lstsq(a, b, rcond=None)[0]
    return float(sol[0]), float(sol[1]), float(np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0)))


def _ridge_points(diff, cx, cy, reach, threshold) -> np.ndarray:
    """Along rays from (cx, cy) every RAY_STEP_DEG, where the difference peaks (N, 2)."""
    angles = np.radians(np.arange(0.0, 360.0, RAY_STEP_DEG))
    radii = np.arange(1.0, reach, 0.5)
    xs = cx + np.cos(angles)[:, None] * radii[None]
    ys = cy + np.sin(angles)[:, None] * radii[None]
    profile = map_coordinates(diff, [ys, xs], order=1, mode="constant", cval=0.0)
    k = profile.argmax(axis=1)
    rows = np.arange(len(angles))
    found = profile[rows, k] > threshold
    return np.c_[xs[rows, k], ys[rows, k]][found]


def detect_circle(image: np.ndarray, background: np.ndarray) -> Detection:
    """The contact circle of a ball press and a quality in [0, 1].

    A ball's difference from the background is a ring: small where the ball's bottom is
    flat, largest where it is steepest, at the edge of the rigid contact. The ring's ridge
    is found along rays from the blob's centroid and a circle fitted to it, twice, dropping
    ridge points off the circle; the shading's brightness differs around the ring (the LEDs,
    the shadows) but where it peaks does not, so the centre is not pulled towards the bright
    side as a thresholded blob's is. The radius is the ridge's (a little inside the visible
    rim: labels from it stay within the contact). Quality: the least of the share of rays
    whose ridge lies on the circle, the ring's contrast over the frame's noise, and how much
    of the circle lies on the image. ``label`` is None where nothing was found."""
    diff = _difference(image, background)
    noise = float(np.median(np.abs(diff - np.median(diff)))) * 1.4826 + 1e-6
    peak = float(diff.max())
    if peak < 6.0 * noise:
        return Detection(None, 0.0, f"no contact: peak difference {peak:.0f} at noise {noise:.1f}")
    threshold = max(6.0 * noise, 0.25 * peak)
    mask = cv2.morphologyEx((diff > threshold).astype(np.uint8), cv2.MORPH_CLOSE,
                            np.ones((5, 5), np.uint8))  # fmt: skip
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    blob = cv2.moments(max(contours, key=cv2.contourArea))
    if blob["m00"] < 30.0:
        return Detection(None, 0.0, "contact too small to label")
    cx, cy = blob["m10"] / blob["m00"], blob["m01"] / blob["m00"]
    reach = 1.3 * np.sqrt(blob["m00"] / np.pi) + 5.0
    r, points = 0.0, np.zeros((0, 2))
    for _ in range(3):
        points = _ridge_points(diff, cx, cy, reach, threshold)
        if len(points) < 12:
            return Detection(None, 0.0, f"only {len(points)} rays cross the contact's ring")
        cx, cy, r = fit_circle(points)
        residual = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r)
        keep = residual < max(2.0, 2.5 * float(np.median(residual)))
        if keep.sum() >= 12:
            cx, cy, r = fit_circle(points[keep])
    if not 3.0 <= r <= reach:
        return Detection(None, 0.0, f"the contact's ring ({r:.1f} px) is not a circle")
    on_circle = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r) < max(2.0, 0.15 * r)
    round_share = float(on_circle.sum()) / (360.0 / RAY_STEP_DEG)
    contrast = min(1.0, (peak / noise) / 30.0)
    h, w = diff.shape
    margin = min(cx, cy, w - 1 - cx, h - 1 - cy)
    on_image = float(np.clip(0.5 + margin / (2.0 * r), 0.0, 1.0))
    quality = float(min(round_share, contrast, on_image))
    scores = (("not round", round_share), ("faint", contrast), ("off the edge", on_image))
    reasons = [name for name, v in scores if v < MIN_AUTO_QUALITY]
    return Detection(CircleLabel(float(cx), float(cy), float(r)), quality, ", ".join(reasons))
