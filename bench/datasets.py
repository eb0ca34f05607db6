"""Seeded, cached tactile datasets shared by the benchmarks (paper Tables I and III).

A dataset is one connector's peg touch and a list of hole touches at given sensor-frame
poses ``T_s_hole`` (mm, degrees), rendered by Taxim at 240×320 with their ground truth
(the deformed gel height, mm). The clean renders are cached as compressed ``.npz`` under
``$TOUCH2INSERT_CACHE`` (default ``~/.cache/touch2insert``), keyed by the recipe's content
hash, the poses and the renderer's version; sensor noise is applied on load from the seed,
so a cache hit and a fresh render give identical frames.

The paper's Table I grid: Δx, Δy ∈ {−4, −3, −2, −1, 1, 2, 3, 4} mm, Δθ ∈ {0, 45, …, 315}°
(512 poses). The peg touch is centred (``T_s_peg`` = identity), so truth ``T_sp_sh`` is
``T_s_hole``. The grid (with dataset seed 1000) is for measuring only; parameters are chosen
on seeded development sets (:data:`POSE_SETS`) drawn over the same ±4 mm range.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np

from cell.contracts import SimTruth, TactileFrame
from cell.geometry import SE2
from cell.recipe import ConnectorRecipe
from plugins.sensor.noise import NoiseModel
from plugins.sensor.taxim_sensor import (
    HEIGHT_PX,
    MM_PER_PIXEL,
    WIDTH_PX,
    gradients,
    no_contact_image,
    render_part,
)

GRID_OFFSETS_MM = (-4, -3, -2, -1, 1, 2, 3, 4)
GRID_ANGLES_DEG = tuple(range(0, 360, 45))


def paper_grid() -> list[SE2]:
    """The 512 poses of the paper's Table I, in a fixed order."""
    return [
        SE2(float(x), float(y), float(t))
        for x, y, t in itertools.product(GRID_OFFSETS_MM, GRID_OFFSETS_MM, GRID_ANGLES_DEG)
    ]


def random_poses(seed: int, count: int, offset_mm: float = 4.0) -> list[SE2]:
    """``count`` development poses: Δx, Δy ~ U(−offset_mm, offset_mm) mm, Δθ ~ U(0, 360)°
    (the cell's real-robot perturbation), drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    xs, ys = rng.uniform(-offset_mm, offset_mm, count), rng.uniform(-offset_mm, offset_mm, count)
    thetas = rng.uniform(0.0, 360.0, count)
    return [SE2(float(x), float(y), float(t)) for x, y, t in zip(xs, ys, thetas, strict=True)]


def edge_poses(seed: int, count: int, inner_mm: float = 3.0, offset_mm: float = 4.0) -> list[SE2]:
    """``count`` development poses near the edge of the view: |Δx|, |Δy| ~ U(inner_mm,
    offset_mm) mm with random signs, Δθ ~ U(0, 360)°, drawn from ``seed`` (where long
    openings run off the view)."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        x, y = rng.uniform(inner_mm, offset_mm, 2) * rng.choice([-1.0, 1.0], 2)
        poses.append(SE2(float(x), float(y), float(rng.uniform(0.0, 360.0))))
    return poses


def inner_poses(seed: int, count: int, offset_mm: float = 2.5) -> list[SE2]:
    """``count`` development poses with the opening in view: Δx, Δy ~ U(−offset_mm,
    offset_mm) mm and Δθ a multiple of 45° drawn uniformly (the turns at which an outline lies
    along the sensor's pixel lattice, as on the grid; its offsets are not drawn from it),
    drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        x, y = rng.uniform(-offset_mm, offset_mm), rng.uniform(-offset_mm, offset_mm)
        poses.append(SE2(float(x), float(y), float(45 * rng.integers(0, 8))))
    return poses


def edge_lattice_poses(
    seed: int, count: int, inner_mm: float = 3.0, offset_mm: float = 4.0
) -> list[SE2]:
    """``count`` development poses with the opening run off the view along the pixel
    lattice: half with |Δx|, |Δy| ~ U(inner_mm, offset_mm) mm (a corner), half with one of
    them so and the other ~ U(−inner_mm, inner_mm) (a side), random signs, and Δθ a multiple
    of 45° drawn uniformly, drawn from ``seed`` (where a deciding feature lies beyond the
    view; the grid's offsets are not drawn from)."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        near = rng.uniform(inner_mm, offset_mm, 2) * rng.choice([-1.0, 1.0], 2)
        if rng.random() < 0.5:  # a side: one coordinate well inside
            near[rng.integers(0, 2)] = rng.uniform(-inner_mm, inner_mm)
        poses.append(SE2(float(near[0]), float(near[1]), float(45 * rng.integers(0, 8))))
    return poses


def grid_subset(count: int) -> list[SE2]:
    """``count`` poses of :func:`paper_grid`: a fixed subset, the same for every seed."""
    grid = paper_grid()
    keep = sorted(np.random.default_rng(512).permutation(len(grid))[:count])
    return [grid[i] for i in keep]


#: Pose sets by name → f(seed, count) → poses. ``grid`` is the paper's (the measuring set);
#: ``random``, ``edge``, ``inner`` and ``edge-lattice`` are the development sets parameters
#: are chosen on.
POSE_SETS: dict[str, Callable[[int, int], list[SE2]]] = {
    "grid": lambda seed, count: grid_subset(count),
    "random": random_poses,
    "edge": edge_poses,
    "inner": inner_poses,
    "edge-lattice": edge_lattice_poses,
}


def cache_dir() -> Path:
    return Path(os.environ.get("TOUCH2INSERT_CACHE", Path.home() / ".cache" / "touch2insert"))


@dataclass
class TouchDataset:
    """Clean renders of one connector; :meth:`frames` adds the seeded sensor noise."""

    recipe: ConnectorRecipe
    poses: list[SE2]
    seed: int
    background_clean: np.ndarray  # (H, W, 3) uint8
    peg_image: np.ndarray  # (H, W, 3) uint8, clean
    peg_gel_mm: np.ndarray  # (H, W) float32
    hole_images: np.ndarray  # (N, H, W, 3) uint8, clean
    hole_gel_mm: np.ndarray  # (N, H, W) float32
    #: Sensor noise on load: pixel sigma (grey levels), illumination and exposure drift
    #: (relative), as recipes/cells/sim.yaml.
    noise_params: tuple[float, float, float] = (1.0, 0.01, 0.01)

    def noise(self, *key: int) -> NoiseModel:
        return NoiseModel(*self.noise_params, np.random.default_rng([self.seed, *key]))

    def background(self) -> TactileFrame:
        return TactileFrame(self.noise(0).apply(self.background_clean), MM_PER_PIXEL, 0.0)

    def _frame(self, image, gel, kind, T_s_part, key) -> TactileFrame:
        gx, gy = gradients(gel.astype(np.float64), MM_PER_PIXEL)
        truth = SimTruth(gel.astype(np.float64), gx, gy, gel > 1e-4, T_s_part)
        return TactileFrame(self.noise(*key).apply(image), MM_PER_PIXEL, 0.0, kind, truth)

    def frames(self, i: int) -> tuple[TactileFrame, TactileFrame]:
        """Pose ``i``'s peg and hole frames, each with its own seeded noise."""
        peg = self._frame(self.peg_image, self.peg_gel_mm, "peg", SE2(), (1, i))
        hole = self._frame(self.hole_images[i], self.hole_gel_mm[i], "hole", self.poses[i], (2, i))
        return peg, hole


def _key(recipe: ConnectorRecipe, poses: list[SE2]) -> str:
    spec = {
        "recipe": recipe.content_hash(),
        "poses": [p.as_dict() for p in poses],
        "taxim": version("taxim"),
        "size": [HEIGHT_PX, WIDTH_PX, MM_PER_PIXEL],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def _render(recipe: ConnectorRecipe, kind: str, T_s_part: SE2) -> tuple[np.ndarray, np.ndarray]:
    image, gel, _ = render_part(recipe, kind, T_s_part)
    return image, gel.astype(np.float32)


def touch_dataset(
    recipe: ConnectorRecipe,
    poses: list[SE2],
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> TouchDataset:
    """Render (or load from the cache) one connector's touches at ``poses``."""
    path = cache_dir() / f"{recipe.name}-{_key(recipe, poses)}.npz"
    if path.exists():
        try:
            d = np.load(path)
            if progress:
                progress(len(poses))
            return TouchDataset(
                recipe,
                poses,
                seed,
                d["background"],
                d["peg_image"],
                d["peg_gel"],
                d["hole_images"],
                d["hole_gel"],
            )
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a torn cache file is re-rendered, never trusted
    peg_image, peg_gel = _render(recipe, "peg", SE2())
    images, gels = [], []
    for i, pose in enumerate(poses):
        image, gel = _render(recipe, "hole", pose)
        images.append(image)
        gels.append(gel)
        if progress:
            progress(i + 1)
    ds = TouchDataset(
        recipe,
        poses,
        seed,
        no_contact_image(),
        peg_image,
        peg_gel,
        np.stack(images),
        np.stack(gels),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    # a name of its own per writer: two processes (or Ray workers) rendering the same set
    # must not rename each other's half-written file
    tmp = path.with_suffix(f".{os.getpid()}-{threading.get_ident()}.tmp.npz")
    np.savez_compressed(
        tmp,
        background=ds.background_clean,
        peg_image=peg_image,
        peg_gel=peg_gel,
        hole_images=ds.hole_images,
        hole_gel=ds.hole_gel_mm,
    )
    tmp.replace(path)
    return ds
