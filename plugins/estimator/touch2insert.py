"""The Touch2Insert estimator (``touch2insert``): the paper's pipeline, section by section.

1. Reconstruct (IV-A): gradient model → Poisson (DCT) → height (mm), background subtracted.
2. Filter (IV-B): flip the hole, keep points higher than a threshold, project to 2-D,
   DBSCAN the hole points and drop the cluster with the largest convex hull. The threshold
   is ``threshold: plateau`` (default): ``plateau_fraction`` of the highest height within
   ``plateau_radius_mm``, at least ``height_floor_mm`` (see
   :func:`filtering.plateau_threshold`); or ``threshold: fixed``: the paper's fixed
   ``z_threshold_mm`` of the recipe.
3. Register (IV-C): 2-D ICP from ``360 / icp_init_step_deg`` initial rotations; the
   hypothesis with the highest inlier ratio gives ``T_sp_sh``.

Confidence is the winner's inlier ratio; ``margin`` is its lead over the best hypothesis
that is not a symmetric twin, and ``ambiguous`` flags a margin below ``ambiguity_margin``.
``opening_cut_by_view`` flags a hole cross-section that reaches the edge of the view (the
estimate's largest errors are there: the cut end pulls the peg cloud along its length).
Parameters come from the recipe's ``process`` block. Plugin params: ``gradient_model``
(``cnn`` default, ``mlp``, ``lut``), ``weights`` (a weights file), ``threads`` (the
cores to use, default 2: the cell PC's two; with two, peg and hole reconstruct in parallel),
``precision`` (the CNN's arithmetic: ``float32``, default, or ``bfloat16``: about 5 ms faster
an estimate on a CPU with native bfloat16 (AVX512-BF16, AMX), slower elsewhere, and a few
percent less accurate on the development poses), ``illumination_correction`` (default true:
each frame is brought to its background's brightness before the gradient model, see
:mod:`plugins.estimator.photometric`; false reads the frames as captured, as the paper).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from cell.contracts import Estimate, Estimator, PluginContext, TactileFrame, check_params
from cell.errors import EstimationError
from plugins.estimator import filtering
from plugins.estimator.cnn_inference import PRECISIONS as CNN_PRECISIONS
from plugins.estimator.gradient_models import BFLOAT16_MODELS, load_model
from plugins.estimator.reconstruction import Reconstructor
from plugins.estimator.registration import (
    CloudGrids,
    canonical_round,
    margin_to_rival,
    multi_start_icp,
)

PARAMS = {
    "gradient_model",
    "weights",
    "ambiguity_margin",
    "subsample_mm",
    "level_sigma_mm",
    "threads",
    "threshold",
    "plateau_fraction",
    "plateau_radius_mm",
    "height_floor_mm",
    "precision",
    "illumination_correction",
}
THRESHOLDS = ("plateau", "fixed")
PRECISIONS = tuple(CNN_PRECISIONS)


def _number(
    params: dict[str, Any], name: str, default: float, valid: Callable[[float], bool], rule: str
) -> float:
    """The numeric plugin param ``name`` (``default`` when absent), or EstimationError
    naming it when it is not a number or breaks ``rule``."""
    raw = params.get(name, default)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise EstimationError(f"touch2insert: {name} must be a number, got {raw!r}") from None
    if not (np.isfinite(value) and valid(value)):
        raise EstimationError(f"touch2insert: {name} must be {rule}, got {value}")
    return value


class Touch2InsertEstimator(Estimator):
    """Reconstruct, filter, register."""

    def __init__(self, params: dict[str, Any], context: PluginContext):
        check_params("touch2insert", params, PARAMS, EstimationError)
        self.recipe = context.recipe
        self.model_name = str(params.get("gradient_model", "cnn"))
        weights = params.get("weights")
        correction = params.get("illumination_correction", True)
        if not isinstance(correction, bool):
            raise EstimationError(
                f"touch2insert: illumination_correction must be true or false, got {correction!r}"
            )
        self.reconstructor = Reconstructor(
            load_model(self.model_name, Path(weights) if weights else None), correction
        )
        # cores to use: with two or more, peg and hole are reconstructed side by side, each
        # with half of them as torch intra-op threads (faster than one frame on two threads)
        self.threads = int(params.get("threads", 2))
        if self.threads < 1:
            raise EstimationError(f"touch2insert: threads must be ≥ 1, got {self.threads}")
        self.reconstructor.model.threads = max(1, self.threads // 2)
        self.precision = str(params.get("precision", "float32"))
        if self.precision not in PRECISIONS:
            raise EstimationError(
                f"touch2insert: precision must be one of {PRECISIONS}, got {self.precision!r}"
            )
        if self.precision == "bfloat16" and self.model_name not in BFLOAT16_MODELS:
            raise EstimationError(
                f"touch2insert: precision bfloat16 is for {sorted(BFLOAT16_MODELS)}, "
                f"not {self.model_name!r}"
            )
        self.reconstructor.model.precision = self.precision
        self._pool = ThreadPoolExecutor(2) if self.threads >= 2 else None
        self._preparing: Future | None = None  # the background started by prepare()
        self.ambiguity_margin = _number(
            params, "ambiguity_margin", 0.03, lambda v: 0.0 <= v < 1.0, "in [0, 1)"
        )
        self.subsample_mm = _number(params, "subsample_mm", 0.12, lambda v: v > 0.0, "> 0")
        # Gaussian width (mm) of the reference surface that removes integration drift
        # (see filtering.masked_level); None = the paper's global levels.
        self.level_sigma_mm = (
            None
            if params.get("level_sigma_mm", 2.0) is None
            else _number(params, "level_sigma_mm", 2.0, lambda v: v > 0.0, "> 0 or null")
        )
        self.threshold = str(params.get("threshold", "plateau"))
        if self.threshold not in THRESHOLDS:
            raise EstimationError(
                f"touch2insert: threshold must be one of {THRESHOLDS}, got {self.threshold!r}"
            )
        self.plateau_fraction = _number(
            params, "plateau_fraction", 0.6, lambda v: 0.0 < v < 1.0, "in (0, 1)"
        )
        self.plateau_radius_mm = _number(params, "plateau_radius_mm", 0.8, lambda v: v > 0.0, "> 0")
        self.height_floor_mm = _number(params, "height_floor_mm", 0.1, lambda v: v >= 0.0, "≥ 0")
        # a hole cluster with less than a tenth of the peg's cross-section cannot be the
        # opening (the recipe's outline area in subsampling cells)
        peg_area_mm2 = float(self.recipe.peg.outline_polygon().area)
        self.min_opening_points = int(0.1 * peg_area_mm2 / self.subsample_mm**2)

    def health(self) -> dict[str, Any]:
        return {
            "ok": True,
            "gradient_model": self.model_name,
            "precision": self.precision,
            "illumination_correction": self.reconstructor.illumination_correction,
        }

    def prepare(self, background: TactileFrame) -> None:
        """Reconstruct the no-contact frame (about 30 ms: a CNN pass and a Poisson solve) on
        the worker pool, while the cell goes on to touch; :meth:`estimate` then finds it
        done. Without a pool (``threads: 1``) it runs here."""
        if self._pool is None:
            self.reconstructor.prepare(background.image)
        else:
            self._preparing = self._pool.submit(self.reconstructor.prepare, background.image)

    def filtered_clouds(self, peg: TactileFrame, hole: TactileFrame, background: TactileFrame):
        """Steps 1–2: the peg and hole height maps and their filtered 2-D clouds (mm)."""
        if self._preparing is not None:
            job, self._preparing = self._preparing, None
            # wait for it so as not to reconstruct the same frame twice; whatever it raised
            # is raised again by the call below, for this estimate's own background
            wait([job])
        self.reconstructor.prepare(background.image)

        def peg_side():
            raw = self.reconstructor.height_mm(peg.image, background.image, peg.mm_per_pixel)
            return self.peg_cloud(raw, peg)

        def hole_side():
            raw = self.reconstructor.height_mm(hole.image, background.image, hole.mm_per_pixel)
            return self.hole_cloud(raw, hole)

        if self._pool is None:
            (peg_h, peg_pts), (hole_h, hole_pts) = peg_side(), hole_side()
        else:
            peg_job = self._pool.submit(peg_side)
            hole_h, hole_pts = hole_side()
            peg_h, peg_pts = peg_job.result()
        return peg_h, hole_h, peg_pts, hole_pts

    def clouds_from_heights(
        self, peg_raw: np.ndarray, hole_raw: np.ndarray, peg: TactileFrame, hole: TactileFrame
    ):
        """Step 2 on given indentation maps (H, W) in mm: relative heights and 2-D clouds."""
        peg_h, peg_pts = self.peg_cloud(peg_raw, peg)
        hole_h, hole_pts = self.hole_cloud(hole_raw, hole)
        return peg_h, hole_h, peg_pts, hole_pts

    def cut_mm(self, height_mm: np.ndarray, frame: TactileFrame) -> float | np.ndarray:
        """The height threshold (mm) for a relative height map (H, W): a scalar or (H, W)."""
        if self.threshold == "fixed":
            return self.recipe.process.z_threshold_mm
        return filtering.plateau_threshold(
            height_mm,
            frame.mm_per_pixel,
            self.plateau_fraction,
            self.plateau_radius_mm,
            self.height_floor_mm,
        )

    def peg_cloud(self, peg_raw: np.ndarray, peg: TactileFrame) -> tuple[np.ndarray, np.ndarray]:
        """Peg height above the untouched gel (H, W) and its thinned cross-section (N, 2), mm."""
        peg_h = filtering.peg_relative_height(peg_raw, peg.mm_per_pixel, self.level_sigma_mm)
        peg_pts = filtering.points_above(peg_h, peg.mm_per_pixel, self.cut_mm(peg_h, peg))
        return peg_h, filtering.grid_subsample(peg_pts, self.subsample_mm)

    def hole_cloud(self, hole_h: np.ndarray, hole: TactileFrame) -> tuple[np.ndarray, np.ndarray]:
        """The hole's indentation (H, W) as given and its cross-section (N, 2), mm: flipped,
        thresholded, thinned, background cluster removed."""
        proc = self.recipe.process
        flipped = filtering.flipped_hole_height(hole_h, hole.mm_per_pixel, self.level_sigma_mm)
        hole_pts = filtering.points_above(flipped, hole.mm_per_pixel, self.cut_mm(flipped, hole))
        hole_pts = filtering.grid_subsample(hole_pts, self.subsample_mm)
        hole_pts, _ = filtering.remove_background(
            hole_pts,
            proc.dbscan_eps_mm,
            proc.dbscan_min_samples,
            filtering.view_bounds_mm(hole_h.shape, hole.mm_per_pixel),
            min_points=self.min_opening_points,
        )
        return hole_h, hole_pts

    def estimate(self, peg, hole, background) -> Estimate:
        if background is None:
            raise EstimationError("touch2insert needs the sensor's no-contact background frame")
        t0 = time.perf_counter()
        clouds = self.filtered_clouds(peg, hole, background)
        return self.register(
            *clouds, t0, f"touch2insert[{self.model_name}]", hole_mm_per_pixel=hole.mm_per_pixel
        )

    def register(
        self,
        peg_h,
        hole_h,
        peg_pts,
        hole_pts,
        t0: float,
        method: str,
        hole_mm_per_pixel: float | None = None,
    ) -> Estimate:
        """Step 3: multi-start ICP of the filtered clouds into an :class:`Estimate`.

        With ``hole_mm_per_pixel`` (the hole frame's scale) it also tells whether the hole
        cloud reaches the edge of the hole map's view (``opening_cut_by_view``).
        """
        proc = self.recipe.process
        if len(peg_pts) < 10:
            raise EstimationError(f"only {len(peg_pts)} peg points above the height threshold")
        if len(hole_pts) < 10:
            raise EstimationError(f"only {len(hole_pts)} hole points left after filtering")
        grids = CloudGrids(peg_pts, hole_pts, self._pool)
        hyps = multi_start_icp(
            peg_pts,
            hole_pts,
            proc.icp_init_step_deg,
            proc.icp_max_iterations,
            proc.icp_inlier_distance_mm,
            grids=grids,
        )
        best = hyps[0]
        anchor = peg_pts.mean(axis=0)
        margin = margin_to_rival(
            hyps,
            grids,
            proc.icp_inlier_distance_mm,
            max(0.5, 5 * proc.icp_inlier_distance_mm),
        )
        transform = best.transform
        cut = hole_mm_per_pixel is not None and filtering.reaches_view_border(
            hole_pts, filtering.view_bounds_mm(hole_h.shape, hole_mm_per_pixel)
        )
        if self.recipe.symmetry_deg == 360:  # a round part has no rotation to estimate
            transform = canonical_round(transform, anchor)
        return Estimate(
            T_sp_sh=transform,
            confidence=float(best.inlier_ratio),
            inlier_ratio=float(best.inlier_ratio),
            margin=float(margin),
            ambiguous=bool(margin < self.ambiguity_margin),
            method=method,
            elapsed_s=time.perf_counter() - t0,
            peg_points_mm=peg_pts,
            hole_points_mm=hole_pts,
            peg_height_mm=peg_h,
            hole_height_mm=hole_h,
            opening_cut_by_view=bool(cut),
        )
