"""2-D ICP from many initial rotations (paper Sec. IV-C, Alg. 1).

The peg cloud is rotated about its centroid by each α in ``0, Δα, …, 360 − Δα``, moved onto
the hole's centroid, and refined by point-to-point ICP (closed-form SE(2) update). All starts
run together in one vectorised solve on grid nearest-neighbour look-ups; the hypothesis with
the highest inlier ratio wins and is refined with exact ``scipy.spatial.cKDTree``
correspondences. Composing the start with the ICP update gives θ̂ = θ* + α* directly.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from cell.geometry import SE2, wrap_deg
from cell.symmetry import Symmetry


@dataclass
class Hypothesis:
    """One ICP run: the transform peg → hole and its score."""

    transform: SE2
    inlier_ratio: float
    rms_mm: float
    start_deg: float


def rigid_2d_parts(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The least-squares SE(2) mapping ``src`` (N, 2) onto ``dst`` (N, 2), as the rotation
    (rad) about ``src``'s centroid and the shift (mm) of that centroid onto ``dst``'s.

    The 2-D closed form of Umeyama's solution (no scale): the angle is
    ``atan2(Σ a×b, Σ a·b)`` over the centred point pairs.
    """
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    cross = (src - cs).T @ (dst - cd)
    angle = float(np.arctan2(cross[0, 1] - cross[1, 0], cross[0, 0] + cross[1, 1]))
    return angle, cs, cd - cs


def best_rigid_2d(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares SE(2) (3×3) mapping ``src`` (N, 2) onto ``dst`` (N, 2)."""
    return rotation_about(*rigid_2d_parts(src, dst))


def rotation_about(angle_rad: float, centre: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The SE(2) matrix (3×3) that rotates by ``angle_rad`` about ``centre`` (2,) and then
    moves by ``shift`` (2,), mm."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    m = np.eye(3)
    m[:2, :2] = ((c, -s), (s, c))
    m[:2, 2] = centre + shift - m[:2, :2] @ centre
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
    max_extrapolation: float = 5.0,
) -> tuple[np.ndarray, float]:
    """Point-to-point ICP from ``start`` (3×3); returns the transform and the final RMS (mm).

    Accelerated after Besl & McKay's (1992) accelerated ICP: point-to-point ICP creeps along
    a filled cloud in ever shorter, aligned steps, so when two successive updates (rotation
    about the cloud's centroid, scaled by its RMS radius, and shift) point the same way and
    the newer is ``r`` times the older, it is extended by ``1 / (1 − r)`` (the steps still to
    come, summed; at most ``max_extrapolation``; 1 turns it off). It reaches the same
    minimum in about half the iterations; on a lattice-like cloud, whose objective has
    ripples, it can stop in a neighbouring one.
    """
    m = start.copy()
    rms = np.inf
    radius = float(np.sqrt(((peg - peg.mean(axis=0)) ** 2).sum(axis=1).mean()))
    previous = None
    for _ in range(max_iterations):
        moved = peg @ m[:2, :2].T + m[:2, 2]
        dist, idx = hole_tree.query(moved)
        angle, centre, shift = rigid_2d_parts(moved, hole[idx])
        update = np.array([angle * radius, *shift])
        gain = 1.0
        if previous is not None and max_extrapolation > 1.0:
            norm, prev_norm = np.linalg.norm(update), np.linalg.norm(previous)
            aligned = update @ previous > 0.98 * norm * prev_norm
            if aligned and 0.0 < norm < prev_norm:
                gain = min(max_extrapolation, prev_norm / (prev_norm - norm))
        previous = update * gain
        m = rotation_about(angle * gain, centre, shift * gain) @ m
        new_rms = float(np.sqrt(np.mean(dist**2)))
        if abs(rms - new_rms) < tolerance_mm:
            rms = new_rms
            break
        rms = new_rms
    return m, rms


def shift_in_view(
    peg: np.ndarray,
    hole: np.ndarray,
    hole_tree: cKDTree,
    start: SE2,
    view_mm: tuple[float, float, float, float],
    inset_mm: float,
    max_iterations: int = 50,
    tolerance_mm: float = 1e-5,
) -> SE2:
    """``start`` (peg → hole) moved, translation only, by ICP of the peg cloud (N, 2), mm,
    onto a hole cloud (M, 2) cut by the view ``(xmin, xmax, ymin, ymax)``, mm, matching only
    the peg points that land at least ``inset_mm`` inside the view. For a round part, whose
    arc left in view pins the centre: a peg point landing beyond the view has its partner
    outside what the touch saw, and one near the edge a partner bent by the integration's
    border, and either pulls the cloud toward the view's centre. ``start`` when fewer than a
    tenth of the points land inside."""
    xmin, xmax, ymin, ymax = view_mm
    moved = start.apply(peg)
    shift = np.zeros(2)
    for _ in range(max_iterations):
        placed = moved + shift
        inside = (
            (placed[:, 0] > xmin + inset_mm) & (placed[:, 0] < xmax - inset_mm)
            & (placed[:, 1] > ymin + inset_mm) & (placed[:, 1] < ymax - inset_mm)
        )  # fmt: skip
        if inside.sum() < max(3, len(peg) // 10):
            return start
        _, idx = hole_tree.query(placed[inside])
        step = (hole[idx] - placed[inside]).mean(axis=0)
        shift = shift + step
        if float(np.hypot(*step)) < tolerance_mm:
            break
    return SE2(start.x_mm + float(shift[0]), start.y_mm + float(shift[1]), start.theta_deg)


class GridNearest:
    """Nearest-neighbour look-up of a 2-D cloud on a fine grid (a distance transform).

    Built once per cloud: every grid cell stores the index of the cloud point nearest to it
    (OpenCV's labelled distance transform of the occupied cells: ~2× faster here than
    ``scipy.ndimage.distance_transform_edt``, and its nearest cell is off by at most a
    fraction of a cell), so a query of any number of points, for all ICP starts at once, is
    one array index. Correspondences are exact to within about a cell; the winning
    hypothesis is refined with an exact KD-tree afterwards.
    """

    def __init__(self, points: np.ndarray, cell_mm: float = 0.02, margin_mm: float = 2.0):
        self.points = points
        self.cell = cell_mm
        self.origin = points.min(axis=0) - margin_mm
        size = np.ceil((points.max(axis=0) + margin_mm - self.origin) / cell_mm).astype(int) + 1
        ij = np.floor((points - self.origin) / cell_mm).astype(int)
        owner = np.full((size[1], size[0]), -1, np.int64)
        owner[ij[:, 1], ij[:, 0]] = np.arange(len(points))
        free = (owner < 0).astype(np.uint8)
        _, labels = cv2.distanceTransformWithLabels(
            free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE, labelType=cv2.DIST_LABEL_PIXEL
        )
        # DIST_LABEL_PIXEL numbers the occupied cells 1, 2, … in row-major order
        owners = np.concatenate([[0], owner[free == 0]])
        self.index = owners[labels]
        self.shape = owner.shape

    def nearest_index(self, pts: np.ndarray) -> np.ndarray:
        """Indices of the nearest cloud points for ``pts`` (..., 2)."""
        ij = ((pts - self.origin) / self.cell).astype(np.int64)  # ≥ 0 inside the grid
        ci = np.clip(ij[..., 0], 0, self.shape[1] - 1)
        ri = np.clip(ij[..., 1], 0, self.shape[0] - 1)
        return self.index[ri, ci]

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (mm) and indices of the nearest cloud points for ``pts`` (..., 2)."""
        idx = self.nearest_index(pts)
        return np.linalg.norm(pts - self.points[idx], axis=-1), idx


class CloudGrids:
    """The grid look-ups (:class:`GridNearest`) of a peg cloud (N, 2) and a hole cloud
    (M, 2), mm, each in its own sensor frame; with a thread ``pool``, the hole's is built
    on it while this thread builds the peg's (OpenCV's transform releases the GIL)."""

    def __init__(
        self, peg_points: np.ndarray, hole_points: np.ndarray, pool: Executor | None = None
    ):
        self.peg_points, self.hole_points = peg_points, hole_points
        hole_job = pool.submit(GridNearest, hole_points) if pool is not None else None
        self.peg = GridNearest(peg_points)
        self.hole = hole_job.result() if hole_job is not None else GridNearest(hole_points)


def grid_inlier_ratios(
    rot: np.ndarray, shift: np.ndarray, grids: CloudGrids, inlier_mm: float, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric inlier ratios (B,) and peg → hole RMS distances (B,), mm, of B placements
    of the peg cloud (rotations (B, 2, 2), shifts (B, 2) in mm), on grid look-ups and every
    ``stride``-th point of either cloud. See :func:`inlier_ratio`."""
    peg, hole = grids.peg_points[::stride], grids.hole_points[::stride]
    d_ph, _ = grids.hole.query(peg[None] @ rot.transpose(0, 2, 1) + shift[:, None, :])
    d_hp, _ = grids.peg.query((hole[None] - shift[:, None, :]) @ rot)  # hole in the peg frame
    ratios = 0.5 * ((d_ph < inlier_mm).mean(axis=1) + (d_hp < inlier_mm).mean(axis=1))
    return ratios, np.sqrt((d_ph**2).mean(axis=1))


def _batched_rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotations (B, 2, 2) and translations (B, 2) mapping src onto dst (B, N, 2)."""
    n = src.shape[1]
    cs, cd = src.mean(axis=1), dst.mean(axis=1)
    cross = src.transpose(0, 2, 1) @ dst - n * cs[:, :, None] * cd[:, None, :]  # (B, 2, 2)
    ang = np.arctan2(cross[:, 0, 1] - cross[:, 1, 0], cross[:, 0, 0] + cross[:, 1, 1])
    rot = _rotations(ang)
    t = cd - (rot @ cs[:, :, None])[:, :, 0]
    return rot, t


def _rotations(angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (B, 2, 2) for angles (B,) in rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def multi_start_icp(
    peg: np.ndarray,
    hole: np.ndarray,
    init_step_deg: float,
    max_iterations: int,
    inlier_mm: float,
    refine_iterations: int = 30,
    refine_tol_mm: float = 1e-6,
    coarse_points: int = 200,
    prune_after: int = 6,
    keep_starts: int = 6,
    score_stride: int = 4,
    grids: CloudGrids | None = None,
) -> list[Hypothesis]:
    """ICP from every initial rotation, all starts in one vectorised solve; best first.

    Each start rotates the peg by α about its centroid and moves it onto the hole's centroid.
    The starts iterate together on grid look-ups. After ``prune_after`` iterations only the
    ``keep_starts`` with the lowest mean residual iterate on (the others keep their pose and
    are scored as they stand; a rival among them is refined by :func:`margin_to_rival`).
    The starts are ranked by their symmetric inlier ratio on every ``score_stride``-th point
    of either cloud (a ratio needs no more; the winner's is recomputed on all of them). The
    winner is then refined with exact KD-tree correspondences until its RMS changes by less
    than ``refine_tol_mm`` (grid look-ups are not enough there: point-to-point ICP creeps
    along a filled cloud, and their cell-sized noise moves where it stops by a few
    hundredths of a mm). ``grids`` are the clouds' look-ups, if already built.
    """
    if len(peg) < 3 or len(hole) < 3:
        return []
    if grids is None:
        grids = CloudGrids(peg, hole)
    hole_nn = grids.hole
    cp, ch = peg.mean(axis=0), hole.mean(axis=0)
    coarse = peg[:: max(1, len(peg) // coarse_points)]  # the starts iterate on a subset
    alphas = np.radians(np.arange(0.0, 360.0, init_step_deg))
    rot = _rotations(alphas)  # (B, 2, 2)
    t = ch - rot @ cp
    active = np.arange(len(alphas))
    for it in range(max_iterations):
        r, tt = rot[active], t[active]
        moved = coarse[None] @ r.transpose(0, 2, 1) + tt[:, None, :]
        idx = hole_nn.nearest_index(moved)
        if it == prune_after and len(active) > keep_starts:
            residual = np.linalg.norm(moved - hole[idx], axis=-1).mean(axis=1)
            best = np.sort(np.argsort(residual)[:keep_starts])
            active, r, tt, moved, idx = active[best], r[best], tt[best], moved[best], idx[best]
        d_rot, d_t = _batched_rigid(moved, hole[idx])
        rot[active] = d_rot @ r
        t[active] = (d_rot @ tt[:, :, None])[:, :, 0] + d_t
        still = (np.abs(d_t).max(axis=1) > 1e-5) | (np.abs(d_rot[:, 1, 0]) > 1e-6)
        active = active[still]
        if len(active) == 0:
            break
    ratios, rms = grid_inlier_ratios(rot, t, grids, inlier_mm, score_stride)
    out = []
    for b in range(len(alphas)):
        m = np.eye(3)
        m[:2, :2], m[:2, 2] = rot[b], t[b]
        tr = SE2.from_matrix(m)
        out.append(
            Hypothesis(
                SE2(tr.x_mm, tr.y_mm, wrap_deg(tr.theta_deg)),
                float(ratios[b]),
                float(rms[b]),
                float(np.degrees(alphas[b])),
            )
        )
    out.sort(key=lambda h: (-h.inlier_ratio, h.rms_mm))
    best = out[0]
    tree = cKDTree(hole)
    m, rms_best = icp_2d(
        peg, hole, tree, best.transform.as_matrix(), refine_iterations, refine_tol_mm
    )
    moved = peg @ m[:2, :2].T + m[:2, 2]
    tr = SE2.from_matrix(m)
    out[0] = Hypothesis(
        SE2(tr.x_mm, tr.y_mm, wrap_deg(tr.theta_deg)),
        inlier_ratio(moved, hole, tree, inlier_mm),
        rms_best,
        best.start_deg,
    )
    return out


def same_placements(
    placed_lookup: cKDTree | GridNearest,
    placed: np.ndarray,
    anchors: tuple[np.ndarray, np.ndarray],
    tol_mm: float,
) -> np.ndarray:
    """For B other placements of the peg cloud, whether each covers the same place as one
    placement (a nearest-point look-up of it: a KD-tree or a :class:`GridNearest`): (B,) bool.

    ``placed`` (B, N, 2) are the other placed clouds, ``anchors`` the cloud's centroid under
    the one placement (2,) and under the others (B, 2). Same means the mean distance from the
    other cloud to the one is within ``tol_mm`` and the centroids land within ``2 × tol_mm``
    (a filled cloud slid along itself overlaps mostly, so the mean alone would pass it).
    """
    near = np.hypot(*(anchors[1] - anchors[0]).T) <= 2.0 * tol_mm
    same = np.zeros(len(placed), bool)
    if near.any():
        cap = 4.0 * tol_mm
        d, _ = placed_lookup.query(placed[near])
        same[near] = np.minimum(d, cap).mean(axis=1) <= tol_mm
    return same


@dataclass
class Rival:
    """The best hypothesis that is not a twin of the winner: its lead over it (inlier ratio,
    both refined and scored alike) and its transform (None when there is none). ``close``
    lists every refined rival within ``close_margin`` of the winner (the first is this one),
    each with its own margin: the placements a measurement must rule out."""

    margin: float
    transform: SE2 | None = None
    close: list[tuple[float, SE2]] = field(default_factory=list)


def margin_to_rival(
    hypotheses: list[Hypothesis],
    grids: CloudGrids,
    inlier_mm: float,
    trans_tol_mm: float,
    symmetry: Symmetry,
    max_refined: int = 8,
    twin_deg: float = 5.0,
    close_margin: float = 0.0,
) -> Rival:
    """Score margin between the best hypothesis and the best one that is not its twin.

    A twin puts the whole peg cloud (N, 2) where the best one does (:func:`same_placements`)
    *and* differs from it by a turn the part's ``symmetry`` allows (within ``twin_deg``): the
    half turn of a nearly symmetric outline lands the cloud on the same place but is a rival,
    not a twin, when the drawing has no such symmetry. A candidate rival is first refined by
    ICP to convergence (up to ``max_refined`` candidates; one that converges onto a twin is
    no rival), as the best one was, and both are
    then scored on all points, so like is compared with like. The refinement, the scores and
    the twin test all use the clouds' grid look-ups: a ratio needs no finer correspondences
    than a 0.02 mm cell, and they are ten times cheaper than a KD-tree.
    """
    if not hypotheses:
        return Rival(0.0)
    best = hypotheses[0]
    peg, hole = grids.peg_points, grids.hole_points
    centre = peg.mean(axis=0)
    probe = peg[:: max(1, len(peg) // 200)]  # a mean distance needs no more points
    to_best = np.linalg.inv(best.transform.as_matrix())

    def twins(mats: np.ndarray) -> np.ndarray:
        """Which of the placements (B, 3, 3) are twins of the best one: (B,) bool. Compared
        in the peg's own frame (each placement followed by the best one's inverse), on the
        peg cloud's grid."""
        rel = to_best[None] @ mats
        rot, shift = rel[:, :2, :2], rel[:, :2, 2]
        placed = probe[None] @ rot.transpose(0, 2, 1) + shift[:, None, :]
        same = same_placements(grids.peg, placed, (centre, rot @ centre + shift), trans_tol_mm)
        turns = np.degrees(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))
        allowed = np.array([symmetry.residual_deg(t) <= twin_deg for t in turns])
        return same & allowed

    def ratio(m: np.ndarray) -> float:
        return float(grid_inlier_ratios(m[None, :2, :2], m[None, :2, 2], grids, inlier_mm)[0][0])

    others = hypotheses[1:]
    if not others:
        return Rival(best.inlier_ratio)
    is_twin = twins(np.stack([h.transform.as_matrix() for h in others]))
    best_ratio = ratio(best.transform.as_matrix())
    found: list[tuple[float, SE2]] = []  # refined rivals: (margin, transform), best first
    refined = 0
    for h in (h for h, twin in zip(others, is_twin, strict=True) if not twin):
        if refined >= max_refined:
            break
        refined += 1
        m, _ = icp_2d(peg, hole, grids.hole, h.transform.as_matrix(), 30, 1e-5)
        if twins(m[None])[0]:
            continue  # a twin once converged: it says nothing against the winner
        tr = SE2.from_matrix(m)
        placed = SE2(tr.x_mm, tr.y_mm, wrap_deg(tr.theta_deg))
        if any(_same_pose(placed, other) for _, other in found):
            continue  # two starts converged on one rival
        found.append((max(0.0, best_ratio - ratio(m)), placed))
        if found[0][0] > close_margin or len(found) >= 3:
            break  # the best rival is clear of the winner, or enough rivals to rule out
    if not found:
        return Rival(best.inlier_ratio)
    found.sort(key=lambda f: f[0])
    close = [f for f in found if f[0] <= close_margin]
    return Rival(found[0][0], found[0][1], close)


def _same_pose(a: SE2, b: SE2, mm: float = 0.05, deg: float = 1.0) -> bool:
    return (
        math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm) <= mm
        and abs(wrap_deg(a.theta_deg - b.theta_deg)) <= deg
    )


def canonical_round(transform: SE2, anchor: np.ndarray) -> SE2:
    """Round part: the rotation-free transform landing ``anchor`` where ``transform`` does."""
    landed = transform.apply(anchor[None])[0]
    return SE2(float(landed[0] - anchor[0]), float(landed[1] - anchor[1]), 0.0)
