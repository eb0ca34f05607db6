"""The paper's baselines (Table I), for the benchmarks only; not cell plugins.

- :func:`without_preprocess`: "w/o preprocess" — flip the hole only, no thresholding, no
  background removal, no 2-D projection: planar (SE(2)) ICP on the raw 3-D clouds.
- :func:`feature_match`: the stand-in for EDTER + OmniGlue (their weights cannot be had
  here): Canny edges of the peg and flipped-hole height maps, ORB features matched by
  Hamming distance, a RANSAC rigid 2-D fit (OpenCV's partial affine, scale dropped).

Both take indentation height maps (H, W) in mm and return ``T_sp_sh`` (mm, degrees).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial import cKDTree

from cell.errors import EstimationError
from cell.geometry import SE2
from plugins.estimator import filtering
from plugins.estimator.registration import best_rigid_2d


def _planar_icp_3d(src: np.ndarray, dst: np.ndarray, T0: np.ndarray, iterations: int):
    """SE(2) ICP on 3-D points: nearest neighbours in 3-D, rigid fit on x, y (z kept)."""
    tree = cKDTree(dst)
    T = T0.copy()
    dist = np.inf
    for _ in range(iterations):
        moved = src.copy()
        moved[:, :2] = src[:, :2] @ T[:2, :2].T + T[:2, 2]
        d, idx = tree.query(moved)
        dist = float(np.mean(d))
        step = best_rigid_2d(moved[:, :2], dst[idx, :2])
        T = step @ T
    return T, dist


def without_preprocess(
    peg_h: np.ndarray,
    hole_h: np.ndarray,
    mm_per_pixel: float,
    init_step_deg: float = 30.0,
    iterations: int = 20,
    subsample: int = 6,
) -> SE2:
    """Flip the hole and register the whole raw clouds (every ``subsample``-th pixel, from
    ``360 / init_step_deg`` starts; coarser than the estimator's, to keep 512 poses cheap)."""

    def cloud(h: np.ndarray) -> np.ndarray:
        pts = filtering.height_to_points(h, mm_per_pixel).reshape(*h.shape, 3)
        return pts[::subsample, ::subsample].reshape(-1, 3).copy()

    peg, hole = cloud(peg_h), cloud(-hole_h)
    hole[:, 2] -= hole[:, 2].min()
    peg[:, 2] -= peg[:, 2].min()
    best = None
    for k in range(int(round(360.0 / init_step_deg))):
        a = math.radians(k * init_step_deg)
        c, s = math.cos(a), math.sin(a)
        T0 = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T, dist = _planar_icp_3d(peg, hole, T0, iterations)
        if best is None or dist < best[1]:
            best = (T, dist)
    T = best[0]
    return SE2(float(T[0, 2]), float(T[1, 2]), math.degrees(math.atan2(T[1, 0], T[0, 0])))


def _edge_image(height_mm: np.ndarray) -> np.ndarray:
    h = height_mm - np.percentile(height_mm, 1)
    u8 = np.clip(255.0 * h / max(float(np.percentile(h, 99.5)), 1e-6), 0, 255).astype(np.uint8)
    u8 = cv2.GaussianBlur(u8, (5, 5), 0)
    return cv2.Canny(u8, 30, 90)


def feature_match(peg_h: np.ndarray, hole_h: np.ndarray, mm_per_pixel: float) -> SE2:
    """ORB on Canny edges + RANSAC rigid fit; raises EstimationError when too few matches."""
    orb = cv2.ORB_create(nfeatures=1000, edgeThreshold=15, patchSize=15)
    kp_p, des_p = orb.detectAndCompute(_edge_image(peg_h), None)
    kp_h, des_h = orb.detectAndCompute(_edge_image(-hole_h), None)
    if des_p is None or des_h is None or len(kp_p) < 3 or len(kp_h) < 3:
        raise EstimationError("feature matching: too few ORB keypoints on the edge images")
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(des_p, des_h)
    if len(matches) < 3:
        raise EstimationError(f"feature matching: {len(matches)} matches")
    src = np.float32([kp_p[m.queryIdx].pt for m in matches])
    dst = np.float32([kp_h[m.trainIdx].pt for m in matches])
    M, _ = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=3.0)
    if M is None:
        raise EstimationError("feature matching: RANSAC found no consistent transform")
    angle = math.atan2(M[1, 0], M[0, 0])
    c, s = math.cos(angle), math.sin(angle)
    h, w = peg_h.shape
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    # pixel map p' = R p + t (scale dropped) in sensor mm about the image centre
    t_px = M[:, 2] + np.array([[c, -s], [s, c]]) @ centre - centre
    return SE2(float(t_px[0] * mm_per_pixel), float(t_px[1] * mm_per_pixel), math.degrees(angle))
