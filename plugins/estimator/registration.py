"""2-D ICP from many initial rotations (paper Sec. IV-C, Alg. 1).

The peg cloud is rotated about its centroid by each α in ``0, Δα, …, 360 − Δα``, moved onto
the hole's centroid, and refined by point-to-point ICP (``scipy.spatial.cKDTree``
correspondences, closed-form SE(2) update). The hypothesis with the highest inlier ratio wins;
composing the start with the ICP update gives θ̂ = θ* + α* directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cell.geometry import SE2, wrap_deg


@dataclass
class Hypothesis:
    """One ICP run: the transform peg → hole and its score."""

    transform: SE2
    inlier_ratio: float
    rms_mm: float
    start_deg: float


def best_rigid_2d(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares SE(2) (3×3) mapping ``src`` (N, 2) onto ``dst`` (N, 2) (Umeyama, no scale)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        vt[1] *= -1
        r = vt.T @ u.T
    m = np.eye(3)
    m[:2, :2] = r
    m[:2, 2] = cd - r @ cs
    return m


def inlier_ratio(
    moved_peg: np.ndarray, hole: np.ndarray, hole_tree: cKDTree, inlier_mm: float
) -> float:
    """Symmetric inlier ratio: the mean of the fractions of peg points near a hole point and of
    hole points near a peg point (one-sided ratios reward a small cloud inside a large one)."""
    d_ph, _ = hole_tree.query(moved_peg, distance_upper_bound=inlier_mm)
    d_hp, _ = cKDTree(moved_peg).query(hole, distance_upper_bound=inlier_mm)
    return 0.5 * (np.isfinite(d_ph).mean() + np.isfinite(d_hp).mean())


def icp_2d(
    peg: np.ndarray,
    hole: np.ndarray,
    hole_tree: cKDTree,
    start: np.ndarray,
    max_iterations: int,
    tolerance_mm: float = 1e-4,
) -> tuple[np.ndarray, float]:
    """Point-to-point ICP from ``start`` (3×3); returns the transform and the final RMS (mm)."""
    m = start.copy()
    rms = np.inf
    for _ in range(max_iterations):
        moved = peg @ m[:2, :2].T + m[:2, 2]
        dist, idx = hole_tree.query(moved)
        step = best_rigid_2d(moved, hole[idx])
        m = step @ m
        new_rms = float(np.sqrt(np.mean(dist**2)))
        if abs(rms - new_rms) < tolerance_mm:
            rms = new_rms
            break
        rms = new_rms
    return m, rms


def multi_start_icp(
    peg: np.ndarray,
    hole: np.ndarray,
    init_step_deg: float,
    max_iterations: int,
    inlier_mm: float,
) -> list[Hypothesis]:
    """Run ICP from every initial rotation; hypotheses sorted best first."""
    if len(peg) < 3 or len(hole) < 3:
        return []
    tree = cKDTree(hole)
    cp, ch = peg.mean(axis=0), hole.mean(axis=0)
    out = []
    for alpha in np.arange(0.0, 360.0, init_step_deg):
        start = (SE2(*ch, 0.0) @ SE2(0.0, 0.0, float(alpha)) @ SE2(*(-cp), 0.0)).as_matrix()
        m, rms = icp_2d(peg, hole, tree, start, max_iterations)
        moved = peg @ m[:2, :2].T + m[:2, 2]
        t = SE2.from_matrix(m)
        out.append(
            Hypothesis(
                SE2(t.x_mm, t.y_mm, wrap_deg(t.theta_deg)),
                inlier_ratio(moved, hole, tree, inlier_mm),
                rms,
                float(alpha),
            )
        )
    out.sort(key=lambda h: (-h.inlier_ratio, h.rms_mm))
    return out


def is_symmetric_twin(
    a: SE2, b: SE2, symmetry_deg, trans_tol_mm: float, rot_tol_deg: float
) -> bool:
    """True when two hypotheses are the same pose up to the part's rotational symmetry."""
    if np.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm) > trans_tol_mm:
        return False
    if symmetry_deg == 360:
        return True
    period = 360.0 if symmetry_deg == "none" else float(symmetry_deg)
    return abs(wrap_deg(a.theta_deg - b.theta_deg, period)) <= rot_tol_deg


def margin_to_rival(
    hypotheses: list[Hypothesis], symmetry_deg, trans_tol_mm: float, rot_tol_deg: float = 5.0
) -> float:
    """Score margin between the best hypothesis and the best one that is not its twin."""
    if not hypotheses:
        return 0.0
    best = hypotheses[0]
    for h in hypotheses[1:]:
        if not is_symmetric_twin(
            best.transform, h.transform, symmetry_deg, trans_tol_mm, rot_tol_deg
        ):
            return best.inlier_ratio - h.inlier_ratio
    return best.inlier_ratio
