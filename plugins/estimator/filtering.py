"""Point-cloud filtering of the paper (Sec. IV-B): flip the hole, threshold height, project
to 2-D, and remove the background cluster with DBSCAN.

Height maps are indentation in mm (H, W); points are sensor-frame (x, y) in mm, shape (N, 2).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull, QhullError, cKDTree

from plugins.sensor.heightmap import pixel_grid_mm, pixel_to_mm


def height_to_points(height_mm: np.ndarray, mm_per_pixel: float) -> np.ndarray:
    """The height map as a 3-D cloud (H*W, 3): sensor-frame x, y and height, mm."""
    xy = pixel_grid_mm(*height_mm.shape, mm_per_pixel)
    return np.column_stack([xy, height_mm.ravel()])


def masked_level(
    height_mm: np.ndarray, mask: np.ndarray, mm_per_pixel: float, sigma_mm: float, step: int = 4
) -> np.ndarray:
    """A smooth surface through the heights where ``mask`` is set (normalised convolution).

    Poisson integration of estimated gradients drifts by a few tenths of a mm across the
    view. The reference surface of a touch (untouched gel around a peg, the housing face
    around a hole) is smooth, so a wide Gaussian average over just those pixels follows the
    drift, and extends it over the pixels it excludes. Computed on a coarser grid.
    """
    coarse_h = height_mm[::step, ::step]
    coarse_m = mask[::step, ::step].astype(np.float64)
    sigma = sigma_mm / (mm_per_pixel * step)
    num = ndimage.gaussian_filter(coarse_h * coarse_m, sigma, mode="nearest")
    den = ndimage.gaussian_filter(coarse_m, sigma, mode="nearest")
    level = np.where(
        den > 1e-3,
        num / np.maximum(den, 1e-3),
        np.median(coarse_h[coarse_m > 0]) if coarse_m.any() else 0.0,
    )
    # bilinear upsampling back to full size (OpenCV's is ~20× faster than ndimage.zoom)
    return cv2.resize(level, height_mm.shape[::-1], interpolation=cv2.INTER_LINEAR)


def remove_drift(rel: np.ndarray, mm_per_pixel: float, sigma_mm: float) -> np.ndarray:
    """Subtract the smooth reference surface from a map that is ~0 on its reference pixels
    and raised on the part (the reference is re-estimated once after the first pass)."""
    for _ in range(2):
        reference = rel < 0.5 * np.percentile(rel, 99.0)
        rel = rel - masked_level(rel, reference, mm_per_pixel, sigma_mm)
    return rel


def peg_relative_height(
    height_mm: np.ndarray, mm_per_pixel: float, sigma_mm: float | None = None
) -> np.ndarray:
    """Peg indentation above the untouched gel around it.

    With ``sigma_mm`` the reference is a smooth surface through the untouched pixels (drift
    removed, an addition to the paper); without it, the image median (the paper's global
    level; a tip covers less than half the view).
    """
    rel = height_mm - np.median(height_mm)
    return rel if sigma_mm is None else remove_drift(rel, mm_per_pixel, sigma_mm)


def flipped_hole_height(
    height_mm: np.ndarray, mm_per_pixel: float, sigma_mm: float | None = None
) -> np.ndarray:
    """The hole cloud flipped along z: 0 on the pressed housing face, positive in the opening
    and wherever the face did not reach, so the hole becomes convex like the peg.

    With ``sigma_mm`` the face level is a smooth surface through the pressed pixels (drift
    removed); without it, the image's 95th percentile (the paper's global flip).
    """
    flipped = np.percentile(height_mm, 95.0) - height_mm
    return flipped if sigma_mm is None else remove_drift(flipped, mm_per_pixel, sigma_mm)


def threshold_points(cloud: np.ndarray, z_threshold_mm: float) -> np.ndarray:
    """Keep points higher than ``z_threshold_mm`` and project them to the plane: (N, 2)."""
    return cloud[cloud[:, 2] > z_threshold_mm, :2]


def points_above(
    height_mm: np.ndarray, mm_per_pixel: float, threshold_mm: float | np.ndarray
) -> np.ndarray:
    """Sensor-frame (x, y) in mm, (N, 2), of the pixels higher than ``threshold_mm`` (a
    scalar, or a per-pixel map (H, W)): the same as :func:`threshold_points` of
    :func:`height_to_points`, without the full cloud."""
    rows, cols = np.nonzero(height_mm > threshold_mm)
    return np.column_stack(pixel_to_mm(rows, cols, height_mm.shape, mm_per_pixel))


def plateau_threshold(
    height_mm: np.ndarray,
    mm_per_pixel: float,
    fraction: float,
    radius_mm: float,
    floor_mm: float,
) -> np.ndarray:
    """A per-pixel threshold (H, W), mm: ``fraction`` of the highest (lightly smoothed)
    height within ``radius_mm``, and never below ``floor_mm``.

    A fixed threshold cuts a wall wherever the reconstruction puts that wall's height; the
    gradient models underestimate steep walls unevenly (one wall of a face may come out at
    0.2 mm, the opposite one at 0.4 mm) and Poisson integration tilts a long plateau. Cutting
    each wall at the same fraction of its own nearby plateau puts the cut at the same place
    on every wall. ``floor_mm`` keeps the untouched gel's noise out.
    """
    # OpenCV's blur and dilation equal ndimage's gaussian_filter(σ = 1 px, truncated at 4σ)
    # and maximum_filter here, at half the time, and release the GIL
    smooth = cv2.GaussianBlur(height_mm, (9, 9), 1.0, borderType=cv2.BORDER_REFLECT)
    size = 2 * max(1, int(round(radius_mm / mm_per_pixel))) + 1
    local_max = cv2.dilate(smooth, np.ones((size, size), np.uint8), borderType=cv2.BORDER_REFLECT)
    return np.maximum(floor_mm, fraction * local_max)


def hull_area(points: np.ndarray) -> float:
    """Convex-hull area (mm²) of a 2-D cluster; 0 for degenerate clusters."""
    if len(points) < 3:
        return 0.0
    try:
        return float(ConvexHull(points).volume)  # in 2-D, ``volume`` is the area
    except QhullError:
        return 0.0


def dbscan_labels(points: np.ndarray, eps_mm: float, min_samples: int) -> np.ndarray:
    """DBSCAN cluster labels (N,) of a 2-D cloud, −1 for noise: sklearn's definition, fast.

    Core points have at least ``min_samples`` points (themselves included) within
    ``eps_mm``; clusters are the connected core points, and a non-core point joins the
    cluster of its nearest core neighbour within ``eps_mm``. The result is the same as
    sklearn's ``DBSCAN`` except where a border point touches two clusters (sklearn keeps the
    first one it expanded). Built on scipy's C KD-tree pairs and graph components because
    sklearn spends ~16 ms on a 6000-point hole cloud here, mostly in per-point Python
    lists; this takes ~2 ms (a 14 000-point audio-jack hole cloud: ~9 ms).
    """
    n = len(points)
    # an unbalanced tree builds ~3× faster and finds the same pairs
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(eps_mm, output_type="ndarray")
    counts = 1 + np.bincount(pairs.ravel(), minlength=n)
    core = counts >= min_samples
    labels = np.full(n, -1, np.int64)
    if not core.any():
        return labels
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    core_idx = np.flatnonzero(core)
    position = np.full(n, -1, np.int64)
    position[core_idx] = np.arange(len(core_idx))
    edges = pairs[both]
    graph = sparse.coo_matrix(
        (np.ones(len(edges)), (position[edges[:, 0]], position[edges[:, 1]])),
        shape=(len(core_idx), len(core_idx)),
    )
    _, components = csgraph.connected_components(graph, directed=False)
    labels[core_idx] = components
    # a border point joins its nearest core neighbour's cluster: among its pairs with a
    # core point, the shortest (pairs sorted by border point, then by distance)
    mixed = pairs[core[pairs[:, 0]] != core[pairs[:, 1]]]
    if len(mixed):
        to_core = np.where(core[mixed[:, 0]], mixed[:, 0], mixed[:, 1])
        from_border = np.where(core[mixed[:, 0]], mixed[:, 1], mixed[:, 0])
        dist = np.hypot(*(points[to_core] - points[from_border]).T)
        order = np.lexsort((dist, from_border))
        first = np.ones(len(order), bool)
        first[1:] = from_border[order[1:]] != from_border[order[:-1]]
        nearest = order[first]
        labels[from_border[nearest]] = labels[to_core[nearest]]
    return labels


#: How close (mm) to the edge of the view a cloud may come before it counts as running on
#: outside it: a little more than one 0.12 mm subsampling cell.
BORDER_MM = 0.15


def remove_background(
    points: np.ndarray,
    eps_mm: float,
    min_samples: int,
    view_mm: tuple[float, float, float, float] | None = None,
    border_mm: float = BORDER_MM,
    min_fraction: float = 0.1,
    min_points: int = 0,
    max_opening_hull_mm2: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cluster the hole points with DBSCAN and drop the background.

    The paper drops the cluster with the largest convex hull. That fails when the housing
    face fills the view: the opening is then the largest cluster and a sliver of border
    artefact survives. With ``view_mm = (xmin, xmax, ymin, ymax)``, the background is instead
    every cluster that reaches the image border (background surrounds a finite face and runs
    off the view), and clusters smaller than ``min_fraction`` of the largest survivor are
    dropped as artefacts. Where every cluster reaches the border (an opening cut by the view),
    the paper's rule applies. Noise points (label −1) are dropped. Clusters of fewer than
    ``min_points`` points are dropped first, as noise: a speck inside the view must not pass
    for the opening while the opening itself, cut by the view, reaches the border. With
    ``max_opening_hull_mm2`` (the largest convex hull a piece of the opening can have), a
    cluster that reaches the border but is no larger than that is kept beside the inner ones:
    a piece of an opening of several pieces (a coaxial ring around its pin) cut by the view.
    Returns ``(kept_points, labels)``.
    """
    if len(points) == 0:
        return points, np.zeros(0, int)
    labels = dbscan_labels(points, eps_mm, min_samples)
    if min_points > 1:
        sizes = np.bincount(labels + 1)  # index 0 counts the noise label −1
        labels = np.where(sizes[labels + 1] >= min_points, labels, -1)
    clusters = [c for c in np.unique(labels) if c >= 0]
    if len(clusters) <= 1:
        return points[labels >= 0], labels

    def paper_rule() -> list[int]:
        areas = {c: hull_area(points[labels == c]) for c in clusters}
        background = max(areas, key=areas.get)
        return [c for c in clusters if c != background]

    inner = []
    if view_mm is not None:
        inner = [
            c for c in clusters if not reaches_view_border(points[labels == c], view_mm, border_mm)
        ]
    if inner and max_opening_hull_mm2 is not None:
        inner += [
            c
            for c in clusters
            if c not in inner and hull_area(points[labels == c]) <= max_opening_hull_mm2
        ]
    if inner:
        sizes = {c: int((labels == c).sum()) for c in inner}
        kept = [c for c in inner if sizes[c] >= min_fraction * max(sizes.values())]
    else:
        kept = paper_rule()
    return points[np.isin(labels, kept)], labels


def reaches_view_border(
    points: np.ndarray, view_mm: tuple[float, float, float, float], border_mm: float = BORDER_MM
) -> bool:
    """True when a cloud (N, 2), mm, comes within ``border_mm`` of the edge of the view
    ``(xmin, xmax, ymin, ymax)``: what it belongs to may go on outside the view."""
    if len(points) == 0:
        return False
    xmin, xmax, ymin, ymax = view_mm
    return bool(
        (points[:, 0].min() < xmin + border_mm)
        or (points[:, 0].max() > xmax - border_mm)
        or (points[:, 1].min() < ymin + border_mm)
        or (points[:, 1].max() > ymax - border_mm)
    )


def view_bounds_mm(
    shape: tuple[int, int], mm_per_pixel: float
) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of pixel centres in the sensor frame, mm."""
    h, w = shape
    hx, hy = (w - 1) / 2 * mm_per_pixel, (h - 1) / 2 * mm_per_pixel
    return -hx, hx, -hy, hy


def grid_subsample(points: np.ndarray, cell_mm: float) -> np.ndarray:
    """One point (the cell mean) per ``cell_mm`` square: an even, deterministic thinning."""
    if len(points) == 0:
        return points
    keys = np.floor(points / cell_mm).astype(np.int64)
    keys -= keys.min(axis=0)
    rows = int(keys[:, 1].max()) + 1
    cell = keys[:, 0] * rows + keys[:, 1]  # one integer per cell, ordered by (x, y) cell
    counts = np.bincount(cell)
    filled = counts > 0
    sx = np.bincount(cell, weights=points[:, 0])[filled]
    sy = np.bincount(cell, weights=points[:, 1])[filled]
    return np.column_stack([sx, sy]) / counts[filled, None]


def fill_enclosed(points: np.ndarray, cell_mm: float) -> np.ndarray:
    """A thinned cloud (N, 2), mm (one point per ``cell_mm`` square, as
    :func:`grid_subsample` leaves it) with every empty square it encloses filled by that
    square's centre: the cross-section without its inner voids."""
    if len(points) == 0:
        return points
    from scipy.ndimage import binary_fill_holes

    keys = np.floor(points / cell_mm).astype(np.int64)
    low = keys.min(axis=0) - 1
    image = np.zeros(tuple(keys.max(axis=0) - low + 2), dtype=bool)
    image[keys[:, 0] - low[0], keys[:, 1] - low[1]] = True
    voids = np.argwhere(binary_fill_holes(image) & ~image)
    if len(voids) == 0:
        return points
    return np.vstack([points, (voids + low + 0.5) * cell_mm])
