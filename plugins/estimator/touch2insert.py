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

4. Decide (beyond the paper): twins are judged by the part's symmetry, computed from its
   drawing; the winner and every rival within ``measure_margin`` are refined on the
   outlines (:mod:`plugins.estimator.boundary_fit`), and a rival left standing, or a near
   twin of the winner (a turn under which the drawing nearly repeats,
   :func:`cell.symmetry.near_twin_turns`, whatever ICP scored it), is ruled out by
   measuring the hole touch where the two disagree (:mod:`plugins.estimator.discriminate`),
   or the estimate is ambiguous.

5. Render and compare (beyond the paper, ``render_correction``, default on): the touch the
   drawing predicts at the estimate, rendered by the simulated Mini and estimated the same
   way, shows the pipeline's own displacement there, which is taken off
   (:mod:`plugins.estimator.synthesis`; ``pipeline_shift_mm``). Only where that model
   reproduces the sensor's no-contact frame: on another sensor it stays off.

Confidence is the winner's inlier ratio; ``margin`` is its lead over the best hypothesis
that is not a twin; ``ambiguous`` flags a rival within ``measure_margin`` or a near twin that
the measurement could not decide (``rival_turn_deg`` then says by how much the estimate could be
turned, ``retouch_at_mm`` where a re-touch would see it; ``evidence`` is the measurement).
``opening_cut_by_view`` flags a hole cross-section that reaches the edge of the view (the
estimate's largest errors are there); such an estimate of an opening wide enough for the
outline model (:func:`boundary_fit.mostly_wide`) is placed by the outlines inside the view
alone, since ICP's filled clouds pull the peg toward what is left of the opening (in view,
such an opening of a part that is not round lands halfway between ICP's landing and the
outline's, :func:`landed_midway`); and, for a part whose rotation rests on one small
feature, it is ambiguous unless measurement rules out a turn of ``PINNED_TURN_DEG`` either
way, all of whose disagreement lies in the view (a key half seen at the view's edge leaves
the turn unpinned).
Parameters come from the recipe's ``process`` block. Plugin params: ``gradient_model``
(``cnn`` default, ``mlp``, ``lut``), ``weights`` (a weights file), ``threads`` (the
cores to use, default 2: the cell PC's two; with two, peg and hole reconstruct in parallel),
``precision`` (the CNN's arithmetic: ``float32``, default, or ``bfloat16``: about 5 ms faster
an estimate on a CPU with native bfloat16 (AVX512-BF16, AMX), slower elsewhere, and a few
percent less accurate on the development poses), ``illumination_correction`` (default true:
each frame is brought to its background's brightness before the gradient model, see
:mod:`plugins.estimator.photometric`; false reads the frames as captured, as the paper),
``poisson_border`` (``auto``, default: ``adjoint`` for a part with a turn to estimate whose
opening, cut by the view, is placed by its outline, ``one-sided`` otherwise; or either
stencil: see :func:`plugins.estimator.poisson.divergence` and :func:`border_for`).
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from cell.calibration import identity_path, read_identity
from cell.contracts import Estimate, Estimator, PluginContext, TactileFrame
from cell.errors import EstimationError
from cell.geometry import SE2, wrap_deg
from cell.params import parse_params
from cell.symmetry import Symmetry, near_twin_turns
from plugins.estimator import boundary_fit, discriminate, filtering, synthesis
from plugins.estimator.domain_gate import domain_problems, model_domain
from plugins.estimator.gradient_models import WEIGHTS_DIR, load_model
from plugins.estimator.photometric import is_grey, match_illumination
from plugins.estimator.reconstruction import Reconstructor
from plugins.estimator.registration import (
    CloudGrids,
    canonical_round,
    inlier_ratio,
    margin_to_rival,
    multi_start_icp,
    shift_in_view,
)
from plugins.estimator.settings import Touch2InsertParams
from plugins.sensor.heightmap import pixel_to_mm

#: how far (mm) the outline fit may move where the winner lands the part and still be its
#: basin, and how far (deg) it may turn it (see Touch2InsertEstimator._outline_refined)
BASIN_MM = 0.5
BASIN_DEG = 20.0
#: how far (mm) the outline fit may move the landing of an opening cut by the view, at least:
#: ICP's filled clouds pull the whole peg cloud toward what is left of a cut opening, by up to
#: half the cut (1.7 mm on the development poses), the outline inside the view does not. A
#: pull of half the cut leaves ICP's placement reaching beyond the view by as much as it
#: pulled, so the basin is that overhang where it is more (:func:`cut_basin_mm`; an HDMI
#: opening turned 90° 4.0–4.1 mm off centre was pulled 2.0 mm, development poses)
CUT_BASIN_MM = 2.0


#: the turn (deg) an estimate of an opening cut by the view must rule out by measurement,
#: either way, for a part whose rotation rests on one small feature (the recipe's
#: ``reversal_touch``; :meth:`Touch2InsertEstimator._turn_not_pinned`): twice the 5° that
#: issue 15 counts as wrong, so that a turn the touch cannot pin to ±10° is not trusted to
#: 5°. Elsewhere the whole outline pins the turn; the measurement, made for features, does
#: not resolve a 10° turn of a small hexagon or square (every cut hex_bit and square_drive
#: estimate of the development poses, random seed 77, would have been refused)
PINNED_TURN_DEG = 10.0
#: mm a peg point must land inside the hole touch's view to count when a round part's cut
#: opening placed by ICP is moved onto what the view shows (:func:`shift_in_view`): the
#: integration bends a cut wall for millimetres in from the edge. Chosen on development
#: poses (rca one-touch mean, edge-lattice 81 / random 77: 0.203 / 0.149 mm without it;
#: 0.121 / 0.127 at 2 mm, 0.098 / 0.116 at 3 mm, 0.111 / 0.116 at 4 mm), confirmed on
#: edge-lattice 83 / random 85 (0.205 / 0.181 → 0.095 / 0.127 mm)
ROUND_CUT_INSET_MM = 3.0
#: a cut opening whose outline in view pins the landing less than this
#: (:func:`boundary_fit.pinning_share`: parallel walls only) is ambiguous: the landing may
#: slide along them. Chosen on development poses: a DE-9 trial pose (random 501 no. 14) slid
#: 0.79 mm, confident, at 0.045–0.060 over noise seeds 82–89; the shipped parts' cut
#: estimates on edge-lattice 81 read 0.083 and more (USB-C, Lightning) but HDMI's already
#: ambiguous 0.049; on edge-lattice 83 and random 77 the lowest not already ambiguous were
#: HDMI 0.043 (0.11 mm off; re-touched either way), Lightning 0.093, USB-C 0.124
SLIDE_PINNED_SHARE = 0.07


def cut_basin_mm(
    transform: SE2, peg_points: np.ndarray, view_mm: tuple[float, float, float, float]
) -> float:
    """How far (mm) the outline fit may move the landing of a cut opening that ``transform``
    places: ``CUT_BASIN_MM``, or the reach of the placed peg cloud (N, 2), mm, beyond the
    view ``(xmin, xmax, ymin, ymax)`` plus ``BASIN_MM`` where that is more."""
    placed = transform.apply(peg_points)
    xmin, xmax, ymin, ymax = view_mm
    lo, hi = placed.min(axis=0), placed.max(axis=0)
    overhang = max(0.0, xmin - lo[0], hi[0] - xmax, ymin - lo[1], hi[1] - ymax)
    return max(CUT_BASIN_MM, float(overhang) + BASIN_MM)


def border_for(choice: str, outline_places_cut: bool, round_part: bool) -> str:
    """The Poisson border stencil for the ``poisson_border`` param. ``auto`` is ``adjoint``
    for a part with a turn to estimate whose opening, cut by the view, is placed by its
    outline: the one-sided stencil loses a wall the view's edge cuts, and with it the
    feature that decides the turn (development poses, edge-lattice 81 and 83, random 77 and
    85). It is ``one-sided`` for a round part and for a narrow opening placed by ICP: with
    the shipped CNN, trained on that stencil, ``adjoint`` loses the last tenth of a
    millimetre of an RCA ring at the view's edge, and it was not measured to help an
    audio jack (README, "Integration at the edge of the view")."""
    if choice != "auto":
        return choice
    return "adjoint" if outline_places_cut and not round_part else "one-sided"


def _turn_from(a: SE2, b: SE2 | None) -> float | None:
    """How far (deg, wrapped) ``b`` is turned from ``a``; None without ``b``."""
    return None if b is None else wrap_deg(b.theta_deg - a.theta_deg)


def turned_about_landing(transform: SE2, anchor: np.ndarray, turn_deg: float) -> SE2:
    """``transform`` followed by a turn of ``turn_deg`` about where it lands ``anchor`` (2,),
    mm (the peg cloud's centre): the same landing, the part turned in place."""
    landed = transform.apply(anchor[None])[0]
    about = SE2(float(landed[0]), float(landed[1]))
    return about @ SE2(0.0, 0.0, turn_deg) @ about.inverse() @ transform


def landing_doubt(transform: SE2, anchor: np.ndarray) -> tuple[float, None, np.ndarray]:
    """The doubt about where ``transform`` lands the peg cloud's centre ``anchor`` (2,), mm
    (a slide): rival turn 0, no evidence, touched again centred on that landing (mm)."""
    return 0.0, None, transform.apply(anchor[None])[0]


def _in_doubt_of_its_landing(est: Estimate, anchor: np.ndarray, t0: float) -> Estimate:
    """``est`` made ambiguous about where it lands the peg cloud's centre ``anchor``
    (:func:`landing_doubt`)."""
    est.ambiguous = True
    est.rival_turn_deg, est.evidence, est.retouch_at_mm = landing_doubt(est.T_sp_sh, anchor)
    est.elapsed_s = time.perf_counter() - t0
    return est


def twin_nearest(transform: SE2, reference: SE2, anchor: np.ndarray, symmetry: Symmetry) -> SE2:
    """The placement equal to ``transform`` under the part's symmetry (turned in place about
    where it lands ``anchor`` (2,), mm) whose turn is nearest ``reference``'s; a round part's
    is turned to ``reference``'s outright (it has no turn to estimate)."""
    turn = wrap_deg(reference.theta_deg - transform.theta_deg)
    if not symmetry.round:
        period = symmetry.period_deg
        turn = period * round(turn / period)
    return turned_about_landing(transform, anchor, turn) if turn else transform


def landed_midway(a: SE2, b: SE2, anchor: np.ndarray) -> SE2:
    """``a``'s turn, landing ``anchor`` (2,), mm, halfway between where ``a`` and ``b`` land
    it (the mean of two landings whose errors are partly independent)."""
    shift = 0.5 * (b.apply(anchor[None])[0] - a.apply(anchor[None])[0])
    return SE2(a.x_mm + float(shift[0]), a.y_mm + float(shift[1]), a.theta_deg)


def _same_placement(
    a: SE2, b: SE2, anchor: np.ndarray, symmetry: Symmetry, mm: float = 0.25, deg: float = 5.0
) -> bool:
    """Whether two transforms place the peg alike: its cloud's centre ``anchor`` (2,), mm,
    lands within ``mm``, and they differ by a turn the part's symmetry allows within
    ``deg`` (a symmetric twin turns about the part's centre, not the frame's origin; the
    tolerances are the twin test's of :func:`margin_to_rival`)."""
    landed = a.apply(anchor[None])[0] - b.apply(anchor[None])[0]
    near = np.hypot(*landed) <= mm
    return bool(near and symmetry.residual_deg(a.theta_deg - b.theta_deg) <= deg)


def in_basin(
    moved: SE2, start: SE2, anchor: np.ndarray, symmetry: Symmetry, mm: float = BASIN_MM
) -> bool:
    """Whether ``moved`` stays in the basin of ``start``: where they land the peg cloud's
    centre ``anchor`` (2,), mm, is within ``mm``, and they differ by at most ``BASIN_DEG``
    or a quarter of the symmetry's period if less."""
    landed = moved.apply(anchor[None])[0] - start.apply(anchor[None])[0]
    turned = abs(wrap_deg(moved.theta_deg - start.theta_deg))
    period = symmetry.period_deg
    limit_deg = min(BASIN_DEG, period / 4.0) if period else BASIN_DEG
    return bool(np.hypot(*landed) <= mm and turned <= limit_deg)


def _require_points(peg_pts: np.ndarray, hole_pts: np.ndarray, least: int = 10) -> None:
    """Refuse clouds too sparse to register."""
    if len(peg_pts) < least:
        raise EstimationError(f"only {len(peg_pts)} peg points above the height threshold")
    if len(hole_pts) < least:
        raise EstimationError(f"only {len(hole_pts)} hole points left after filtering")


def _check_colour(*frames: TactileFrame) -> None:
    """Refuse grey frames (:func:`plugins.estimator.photometric.is_grey`), naming which."""
    grey = [f.kind or "background" for f in frames if is_grey(f.image)]
    if grey:
        raise EstimationError(
            f"the {', '.join(grey)} frame{'s are' if len(grey) > 1 else ' is'} grey (the colour "
            "channels equal): a GelSight frame's colours carry the surface's slopes; record "
            "colour frames (the camera's colour format, not mono or Y only)"
        )


@dataclass(frozen=True)
class _TouchMasks:
    """Full-resolution masks of one estimate's touches (see Touch2InsertEstimator._masks)."""

    peg_mask: np.ndarray
    peg_mm_per_pixel: float
    hole_fill: np.ndarray
    opening: np.ndarray
    hole_mm_per_pixel: float
    peg_outline: np.ndarray

    @cached_property
    def field(self) -> boundary_fit.DistanceField:
        """The opening's signed distance field (built once, on first use)."""
        return boundary_fit.DistanceField.of(self.opening, self.hole_mm_per_pixel)

    @cached_property
    def peg_field(self) -> boundary_fit.DistanceField:
        """The peg mask's signed distance field (built once, on first use)."""
        return boundary_fit.DistanceField.of(self.peg_mask, self.peg_mm_per_pixel)


class Touch2InsertEstimator(Estimator):
    """Reconstruct, filter, register."""

    Params = Touch2InsertParams
    #: the synthetic peg touch's clouds and the background they were computed on (its hash)
    _synthetic_peg: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None

    def __init__(self, params: dict[str, Any], context: PluginContext):
        p = parse_params("touch2insert", Touch2InsertParams, params)
        self.recipe = context.recipe
        self.calibration = read_identity(Path(p.calibration)) if p.calibration else None
        self.model_name = self.calibration.model if self.calibration else p.gradient_model
        self.calibration_file = p.calibration
        weights = p.calibration or p.weights
        opening = self.recipe.hole.opening_polygon()
        #: an opening cut by the view is placed by its outline (one wide enough for it)
        self.outline_places_cut = boundary_fit.mostly_wide(opening)
        self.reconstructor = Reconstructor(
            load_model(self.model_name, Path(weights) if weights else None),
            p.illumination_correction,
            border_for(p.poisson_border, self.outline_places_cut, self.recipe.symmetry.round),
        )
        weights_file = Path(weights) if weights else WEIGHTS_DIR / f"{self.model_name}.npz"
        #: what the model's calibration frames looked like (None: no gate)
        self.domain = model_domain(weights_file) if p.domain_gate else None
        #: the identity of the weights in use (a calibration's, the shipped ones'), if any
        self.weights_file = weights_file
        self.identity = self.calibration or (
            read_identity(weights_file) if identity_path(weights_file).is_file() else None
        )
        self.threads = p.threads
        self.reconstructor.model.threads = max(1, self.threads // 2)
        self.precision = p.precision
        self.reconstructor.model.precision = self.precision
        self._pool = ThreadPoolExecutor(2) if self.threads >= 2 else None
        self._preparing: Future | None = None  # the background started by prepare()
        self.ambiguity_margin = p.ambiguity_margin
        self.measure_margin = p.measure_margin
        self.subsample_mm = p.subsample_mm
        self.level_sigma_mm = p.level_sigma_mm
        self.threshold = p.threshold
        self.plateau_fraction = p.plateau_fraction
        self.plateau_radius_mm = p.plateau_radius_mm
        self.height_floor_mm = p.height_floor_mm
        # a hole cluster with less than a tenth of the peg's cross-section cannot be the
        # opening (the recipe's outline area in subsampling cells)
        peg_outline = self.recipe.peg.outline_polygon()
        peg_area_mm2 = float(peg_outline.area)
        #: the recipe's peg outline has no inner ring (a ring-shaped peg has)
        self.peg_outline_solid = not any(g.interiors for g in getattr(peg_outline, "geoms",
                                                                        [peg_outline]))  # fmt: skip
        self.min_opening_points = int(0.1 * peg_area_mm2 / self.subsample_mm**2)
        # an opening of several pieces: a piece cut by the view is no larger than the whole
        # opening's hull with its lead-in (a background around a finite face is)
        self.max_opening_hull_mm2 = None
        #: turns (deg) under which the drawing nearly repeats, though the part's symmetry
        #: does not allow them: one would score within ``measure_margin`` of the true pose on
        #: a perfect touch, so each the measurement can see (_measurable_twins) is measured
        #: at the winner's landing whatever ICP scored it
        self.near_twins = near_twin_turns(
            [peg_outline, opening], self.recipe.symmetry, self.measure_margin
        )
        self._twins_by_scale: dict[float, tuple[float, ...]] = {}
        #: render and compare (:mod:`synthesis`); None: off
        self.forward = synthesis.ForwardModel(self.recipe) if p.render_correction else None
        if getattr(opening, "geoms", None) is not None and len(opening.geoms) > 1:
            grown = opening.convex_hull.buffer(self.recipe.hole.chamfer_mm + 0.3)
            self.max_opening_hull_mm2 = float(grown.area)

    @property
    def lands_midway_in_view(self) -> bool:
        """Whether an opening in view lands halfway between ICP and its outline
        (:meth:`_landed_in_view`): for a part with a turn to estimate whose opening the
        outline model fits, the set it was measured and chosen on. A round part (the audio
        jack) keeps ICP's landing, as every table of the paper's three connectors measured
        it."""
        return self.outline_places_cut and not self.recipe.symmetry.round

    def health(self) -> dict[str, Any]:
        out = {
            "ok": True,
            "gradient_model": self.model_name,
            "domain_gate": "on" if self.domain is not None else "off",
            "precision": self.precision,
            "illumination_correction": self.reconstructor.illumination_correction,
            "poisson_border": self.reconstructor.poisson_border,
            "render_correction": "on" if self.forward is not None else "off",
        }
        if self.identity is not None:
            c = self.identity
            out.update({
                "calibration": str(self.weights_file),
                "calibration_sensor": c.sensor_serial,
                "calibration_created": c.created,
                "calibration_age_days": round(c.age_days(), 1),
                "calibration_mm_per_pixel": c.mm_per_pixel,
                "calibration_held_out_mae": round(c.held_out_mae, 4),
            })  # fmt: skip
        return out

    def prepare(self, background: TactileFrame) -> None:
        """Reconstruct the no-contact frame (about 30 ms: a CNN pass and a Poisson solve) on
        the worker pool, while the cell goes on to touch; :meth:`estimate` then finds it
        done. Without a pool (``threads: 1``) it runs here."""
        if self._pool is None:
            self.reconstructor.prepare(background.image)
        else:
            self._preparing = self._pool.submit(self.reconstructor.prepare, background.image)

    def filtered_clouds(
        self,
        peg: TactileFrame,
        hole: TactileFrame,
        background: TactileFrame,
        peg_clouds: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        """Steps 1–2: the peg and hole height maps and their filtered 2-D clouds (mm);
        ``peg_clouds`` (the peg's, already computed from ``peg`` and ``background``) skips
        the peg's."""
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

        if peg_clouds is not None:
            (peg_h, peg_pts), (hole_h, hole_pts) = peg_clouds, hole_side()
        elif self._pool is None:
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
        return self._cut(height_mm, frame.mm_per_pixel)

    def _cut(self, height_mm: np.ndarray, mm_per_pixel: float) -> float | np.ndarray:
        if self.threshold == "fixed":
            return self.recipe.process.z_threshold_mm
        return filtering.plateau_threshold(
            height_mm,
            mm_per_pixel,
            self.plateau_fraction,
            self.plateau_radius_mm,
            self.height_floor_mm,
        )

    def peg_cloud(self, peg_raw: np.ndarray, peg: TactileFrame) -> tuple[np.ndarray, np.ndarray]:
        """Peg height above the untouched gel (H, W) and its thinned cross-section (N, 2), mm."""
        peg_h = filtering.peg_relative_height(peg_raw, peg.mm_per_pixel, self.level_sigma_mm)
        peg_pts = filtering.points_above(peg_h, peg.mm_per_pixel, self.cut_mm(peg_h, peg))
        peg_pts = filtering.grid_subsample(peg_pts, self.subsample_mm)
        if self.peg_outline_solid:
            # a recess in the tip (a plug's mouth) leaves a void the opening does not have:
            # what must pass the opening is the peg's outline
            peg_pts = filtering.fill_enclosed(peg_pts, self.subsample_mm)
        return peg_h, peg_pts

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
            max_opening_hull_mm2=self.max_opening_hull_mm2,
        )
        return hole_h, hole_pts

    def _masks(
        self, peg_h, peg_mm_per_pixel: float, hole_h, hole_mm_per_pixel: float, grids: CloudGrids
    ) -> _TouchMasks:
        """The touches at full resolution: the peg's part mask, the hole's opening fill in
        [0, 1] (flipped height over twice the cut, near the filtered hole cloud: the
        background dropped) and the opening's mask (fill of the cut and more, next to the
        cloud)."""
        flipped = filtering.flipped_hole_height(hole_h, hole_mm_per_pixel, self.level_sigma_mm)
        cut = self._cut(flipped, hole_mm_per_pixel)
        fill = np.clip(flipped / (2.0 * np.maximum(cut, 1e-6)), 0.0, 1.0)
        rows, cols = np.nonzero(fill > 0)
        xy = np.column_stack(pixel_to_mm(rows, cols, fill.shape, hole_mm_per_pixel))
        near, _ = grids.hole.query(xy)
        keep = near <= 0.5  # mm: the opening's rounded corners, not the background
        hole_fill = np.zeros_like(fill)
        hole_fill[rows[keep], cols[keep]] = fill[rows[keep], cols[keep]]
        tight = near <= 2.0 * self.subsample_mm
        opening = np.zeros(fill.shape, bool)
        opening[rows[tight], cols[tight]] = fill[rows[tight], cols[tight]] >= 0.5
        peg_mask = peg_h > self._cut(peg_h, peg_mm_per_pixel)
        return _TouchMasks(
            peg_mask,
            peg_mm_per_pixel,
            hole_fill,
            opening,
            hole_mm_per_pixel,
            boundary_fit.outline_points(peg_mask, peg_mm_per_pixel, step=2),
        )

    def _outline_refined(
        self,
        transform: SE2,
        masks: _TouchMasks,
        anchor: np.ndarray | None = None,
        basin_mm: float = BASIN_MM,
        passes: int = 1,
    ) -> SE2:
        """``transform`` refined on the outlines (:mod:`plugins.estimator.boundary_fit`), in
        ``passes`` fits each from the last; unchanged when a fit lacks points or, with
        ``anchor`` (the peg cloud's centre, (2,), mm), the result leaves ICP's basin: the
        winner keeps its place, while a rival may fall onto another. The basin is where the
        part lands, not the frame's origin (a turn about a part 4 mm off the origin moves the
        origin's image by more than the part): the anchor lands within ``basin_mm`` and the
        turn is within ``BASIN_DEG``, or a quarter of the symmetry's period if less (a
        quarter turn of a square is another placement, never a ripple). ICP's lattice
        ripples stop it up to about 9° off (development poses)."""
        moved = transform
        for _ in range(passes):
            fit = boundary_fit.fit_outline(masks.peg_outline, masks.field, moved)
            if not np.isfinite(fit.rms_mm):
                return transform
            moved = fit.transform
        if anchor is not None and not in_basin(
            moved, transform, anchor, self.recipe.symmetry, basin_mm
        ):
            return transform
        return moved

    def _turned_by_outline(self, transform: SE2, masks: _TouchMasks, anchor: np.ndarray) -> SE2:
        """The winner turned as the outlines say (the boundary pins a turn that the filled
        clouds' lattices blur), about where it lands the peg cloud's centre ``anchor`` (2,),
        mm: the filled clouds' centring is robust to how far short of its walls the gel
        bulges, the outline's is not."""
        turned = self._outline_refined(transform, masks, anchor)
        if turned is transform:
            return transform
        landed = transform.apply(anchor[None])[0]
        rot = SE2(0.0, 0.0, turned.theta_deg)
        shift = landed - rot.apply(anchor[None])[0]
        return SE2(float(shift[0]), float(shift[1]), turned.theta_deg)

    def _landed_by_outline(
        self, transform: SE2, masks: _TouchMasks, peg_pts: np.ndarray, view
    ) -> SE2:
        """The estimate of an opening cut by the view, placed by the outlines alone (turn and
        landing): only the outline inside the view counts there, while ICP's filled clouds
        pull the peg cloud toward the part of the opening left in view. Two passes (the first
        starts up to :func:`cut_basin_mm` off, with most of the outline beyond the fit's
        reach), kept within that basin about the peg cloud's centre."""
        basin = cut_basin_mm(transform, peg_pts, view)
        anchor = peg_pts.mean(axis=0)
        return self._outline_refined(transform, masks, anchor, basin, passes=2)

    def _landed_in_view(self, transform: SE2, masks: _TouchMasks, anchor: np.ndarray) -> SE2:
        """The estimate of an opening in view, wide enough for the outline model: landed
        halfway between ICP's landing and the outline's (:func:`landed_midway`; two passes,
        within ``BASIN_MM`` of ``anchor``'s landing, the peg cloud's centre (2,), mm). The
        filled clouds and the outline err apart (the lattices, the bulge short of the walls),
        and their mean is the better landing on the development poses (README, "Holes cut
        by the view")."""
        outline = self._outline_refined(transform, masks, anchor, BASIN_MM, passes=2)
        return transform if outline is transform else landed_midway(transform, outline, anchor)

    def _turned_at_landing(
        self, winner: SE2, turn_deg: float, masks: _TouchMasks, anchor: np.ndarray
    ) -> SE2:
        """``winner`` turned by ``turn_deg`` about where it lands the peg cloud's centre
        ``anchor`` (2,), mm, then refined on the outlines within its basin."""
        turned = turned_about_landing(winner, anchor, turn_deg)
        return self._outline_refined(turned, masks, anchor)

    def _measurable_twins(self, mm_per_pixel: float) -> tuple[float, ...]:
        """The near twins (deg) that the measurement could tell from the part on a hole touch
        of ``mm_per_pixel`` (:func:`discriminate.turn_measurable`); the others, a hexagon's
        30° turn, differ too thinly for it and are left to ICP's margin (cached by scale)."""
        if mm_per_pixel not in self._twins_by_scale:
            peg, ramp = self.recipe.peg.outline_polygon(), 0.5 * self.recipe.hole.chamfer_mm
            self._twins_by_scale[mm_per_pixel] = tuple(
                t
                for t in self.near_twins
                if discriminate.turn_measurable(peg, t, mm_per_pixel, ramp)
            )
        return self._twins_by_scale[mm_per_pixel]

    def _near_twin_of(
        self, winner: SE2, turn_deg: float, masks: _TouchMasks, anchor: np.ndarray
    ) -> SE2:
        """``winner``'s near twin turned by ``turn_deg``: the winner composed with the turn
        that maps the peg touch's outline nearly onto itself (fitted on the peg touch, which
        sees the whole peg, from a turn about the peg cloud's centre ``anchor`` (2,), mm). The
        turn is about the part's own centre of
        near symmetry, not about the cloud's centre, which a latch or a key moves off it (an
        RJ45's half turn about its cloud's centre lands 0.5–1 mm off, development poses). It
        is not refined again: the two then differ only where the drawing does not repeat,
        which is where the measurement looks (an outline fit of a cut opening may slide the
        twin along the cut, and the comparison would measure the slide)."""
        start = turned_about_landing(SE2(0.0, 0.0, 0.0), anchor, turn_deg)
        fit = boundary_fit.fit_outline(masks.peg_outline, masks.peg_field, start)
        found = np.isfinite(fit.rms_mm) and in_basin(
            fit.transform, start, anchor, self.recipe.symmetry, CUT_BASIN_MM
        )
        self_twin = fit.transform if found else start
        return winner @ self_twin

    def _settled_cut(
        self, transform: SE2, masks: _TouchMasks, peg_pts: np.ndarray, view, ambiguous: bool
    ):
        """The estimate of an opening cut by the view: placed by its outline where the opening
        is wide enough (:meth:`_landed_by_outline`), and, for an estimate not already
        ambiguous, the doubt about it as (rival turn deg, evidence, re-touch centre mm or
        None), or None: a landing the outline in view does not pin (``SLIDE_PINNED_SHARE``:
        a slide, rival turn 0, touched again centred on the landing), or, for a part whose
        rotation rests on one small feature, a turn (:meth:`_turn_not_pinned`). Returns
        (transform, doubt)."""
        if self.outline_places_cut:
            transform = self._landed_by_outline(transform, masks, peg_pts, view)
        if ambiguous:
            return transform, None
        anchor = peg_pts.mean(axis=0)
        if (
            boundary_fit.pinning_share(masks.peg_outline, masks.field, transform)
            < SLIDE_PINNED_SHARE
        ):
            return transform, landing_doubt(transform, anchor)
        if not self.recipe.reversal_touch:
            return transform, None
        doubt = self._turn_not_pinned(transform, masks, peg_pts, view)
        if doubt is None:
            return transform, None
        turn, evidence, where = doubt
        retouch_at = None
        if where is not None:
            landed = transform.apply(anchor[None])[0]
            retouch_at = discriminate.retouch_centre(landed, where, view)
        return transform, (turn, evidence, retouch_at)

    def _turn_not_pinned(
        self, transform: SE2, masks: _TouchMasks, peg_pts: np.ndarray, view
    ) -> tuple[float, float | None, np.ndarray | None] | None:
        """For an opening cut by the view: the first turn of ±``PINNED_TURN_DEG`` about where
        ``transform`` lands the peg cloud's centre that is not ruled out, with the evidence
        (None: not measured) and where the two disagree (hole-touch frame, mm); None when
        both are ruled out. A turn is ruled out by the measurement where the two disagree
        (:func:`plugins.estimator.discriminate.compare`), and only if all of that lies in the
        view the measurement reads (``view`` (xmin, xmax, ymin, ymax), mm, less
        ``discriminate.VIEW_INSET_MM``): a cut can leave the feature that pins the turn (a
        key) half seen at the view's edge, the outline fit then turns the part to what is
        left of it, and the half left in view reads as the turn's (an M12 5.7° off, its key
        0.2 mm over the inset, development poses)."""
        anchor = peg_pts.mean(axis=0)
        apart_mm = 2.0 * discriminate.MARGIN_PX * masks.hole_mm_per_pixel
        for turn in (PINNED_TURN_DEG, -PINNED_TURN_DEG):
            turned = turned_about_landing(transform, anchor, turn)
            apart = discriminate.disagreement_points(peg_pts, transform, turned, apart_mm)
            if filtering.reaches_view_border(apart, view, discriminate.VIEW_INSET_MM):
                return turn, None, apart.mean(axis=0)
            verdict = self._measure(transform, turned, masks, peg_pts)
            if not verdict.first_wins:
                return turn, verdict.evidence, verdict.where_mm
        return None

    def _measure(
        self, a: SE2, b: SE2, masks: _TouchMasks, peg_pts: np.ndarray
    ) -> discriminate.Verdict:
        """The hole touch measured where placements ``a`` and ``b`` disagree
        (:func:`plugins.estimator.discriminate.compare`, clear of the hole's lead-in)."""
        return discriminate.compare(
            masks.peg_mask, masks.peg_mm_per_pixel, masks.hole_fill, masks.hole_mm_per_pixel,
            a, b, peg_pts, ramp_mm=0.5 * self.recipe.hole.chamfer_mm,
        )  # fmt: skip

    def _decide(
        self, best: SE2, rivals: list[SE2], masks: _TouchMasks, peg_pts: np.ndarray
    ) -> discriminate.Decision:
        """Measure ``best`` against each close rival where they disagree, keeping the winner
        of each comparison; the first comparison the measurement cannot decide stops it."""
        anchor = peg_pts.mean(axis=0)
        return discriminate.tournament(
            best,
            rivals,
            lambda a, b: self._measure(a, b, masks, peg_pts),
            same=lambda a, b: _same_placement(a, b, anchor, self.recipe.symmetry),
        )  # fmt: skip

    def _ratio(self, transform: SE2, grids: CloudGrids) -> float:
        """The symmetric inlier ratio of the peg cloud placed by ``transform``."""
        peg, hole = grids.peg_points, grids.hole_points
        inlier = self.recipe.process.icp_inlier_distance_mm
        return inlier_ratio(transform.apply(peg), hole, cKDTree(hole), inlier)

    def estimate(self, peg, hole, background) -> Estimate:
        if background is None:
            raise EstimationError("touch2insert needs the sensor's no-contact background frame")
        self._check_scale(peg, hole, background)
        _check_colour(peg, hole, background)
        self._check_domain(peg, hole, background)
        t0 = time.perf_counter()
        est = self._estimated(peg, hole, background, t0)
        if self.forward is not None:
            est = self._rendered_and_compared(est, peg, background, t0)
        return est

    def _estimated(self, peg, hole, background, t0: float, peg_clouds=None) -> Estimate:
        """Steps 1-4 on one touch pair (``peg_clouds``: see :meth:`filtered_clouds`)."""
        clouds = self.filtered_clouds(peg, hole, background, peg_clouds)
        return self.register(
            *clouds,
            t0,
            f"touch2insert[{self.model_name}]",
            hole_mm_per_pixel=hole.mm_per_pixel,
            peg_mm_per_pixel=peg.mm_per_pixel,
        )

    def _rendered_and_compared(self, est: Estimate, peg, background, t0: float) -> Estimate:
        """``est`` less the pipeline's own displacement at it (:mod:`synthesis`): the touch
        the drawing predicts there, rendered by the forward model and estimated the same way.
        Left as it is where the model does not reproduce the sensor's no-contact frame, or
        the synthetic touch does not come back near the estimate; an estimate of an opening
        cut by the view, not already in doubt, is then left in doubt of its landing, and so
        is one whose corrected placement does not reproduce it (:meth:`_reproduces`)."""
        if self.forward.mismatch(background) > synthesis.BACKGROUND_MISMATCH_MAX:
            return est
        anchor = est.peg_points_mm.mean(axis=0)
        back = self._pipeline_answer(est.T_sp_sh, est, anchor, peg, background)
        if back is None:
            return est
        # the cut is where the pipeline's displacement is least smooth (what the view shows
        # of the opening changes with its placement): there the correction is checked
        checked = est.opening_cut_by_view and not est.ambiguous
        shift_mm, turn_deg = synthesis.displacement(est.T_sp_sh, back, anchor)
        if shift_mm > synthesis.MAX_SHIFT_MM or turn_deg > synthesis.MAX_TURN_DEG:
            return _in_doubt_of_its_landing(est, anchor, t0) if checked else est
        corrected = synthesis.displacement_taken_off(est.T_sp_sh, back)
        again = None  # the pipeline's answer on the touch rendered at ``corrected``
        if self.recipe.reversal_touch:
            corrected, again = self._turn_if_explained(
                corrected, est, back, anchor, peg, background
            )
        moved = corrected.apply(anchor[None])[0] - est.T_sp_sh.apply(anchor[None])[0]
        if checked and not self._reproduces(corrected, est, anchor, peg, background, again):
            return _in_doubt_of_its_landing(est, anchor, t0)
        if est.retouch_at_mm is not None:  # where to touch again moves with the landing
            est.retouch_at_mm = np.asarray(est.retouch_at_mm, float) + moved
        est.T_sp_sh = corrected
        est.pipeline_shift_mm = shift_mm
        est.elapsed_s = time.perf_counter() - t0
        return est

    def _pipeline_answer(
        self, T_s_hole: SE2, est: Estimate, anchor: np.ndarray, peg, background
    ) -> SE2 | None:
        """The pipeline's estimate of the touch the forward model renders with the opening at
        ``T_s_hole``, taken to the symmetric twin nearest ``est``'s (turned about where it
        lands the peg cloud's centre ``anchor``); None if that touch leaves too little to
        register."""
        try:
            synthetic_peg = self.forward.peg_frame(peg)
            synthetic_hole = self.forward.hole_frame(T_s_hole, peg)
            peg_clouds = self._synthetic_peg_clouds(synthetic_peg, background)
            start = time.perf_counter()
            again = self._estimated(synthetic_peg, synthetic_hole, background, start, peg_clouds)
        except EstimationError:
            return None
        return twin_nearest(again.T_sp_sh, est.T_sp_sh, anchor, self.recipe.symmetry)

    def _turn_if_explained(
        self, corrected: SE2, est: Estimate, back: SE2, anchor: np.ndarray, peg, background
    ) -> tuple[SE2, SE2 | None]:
        """For a part whose turn rests on one small feature: ``corrected`` if its turn is
        clearly the better explanation of the observed estimate
        (:func:`synthesis.turn_explained`), with the pipeline's answer on the touch rendered
        there; otherwise the corrected landing at the estimate's own turn, and None. A turn
        read off a key a few pixels wide is not a smooth function of the placement: where
        the displacement jumps between the estimate and its correction, taking it off would
        add the jump (M12, development poses random 77 and 79, edge-lattice 78: always taken
        off, 5 of 136 turns 1-3.5° worse)."""
        again = self._pipeline_answer(corrected, est, anchor, peg, background)
        if again is not None and synthesis.turn_explained(est.T_sp_sh, back, again):
            return corrected, again
        t = est.T_sp_sh
        moved = corrected.apply(anchor[None])[0] - t.apply(anchor[None])[0]
        return SE2(t.x_mm + float(moved[0]), t.y_mm + float(moved[1]), t.theta_deg), None

    def _reproduces(
        self,
        corrected: SE2,
        est: Estimate,
        anchor: np.ndarray,
        peg,
        background,
        again: SE2 | None = None,
    ) -> bool:
        """Whether the touch rendered at ``corrected`` comes back, through the pipeline,
        within ``MAX_SHIFT_MM`` and ``MAX_TURN_DEG`` of the observed estimate ``est``, as it
        must if the pipeline's displacement is about the same at the estimate and at the
        truth: at the view's corner it can jump between the two (development poses, an RJ45
        cut at a corner: the correction took 0.26 and 0.34 mm to 0.60 and 0.75, and the
        touches rendered there came back 1.9 and 0.5 mm away)."""
        if again is None:  # not rendered at this placement yet
            again = self._pipeline_answer(corrected, est, anchor, peg, background)
        if again is None:
            return False
        shift_mm, turn_deg = synthesis.displacement(est.T_sp_sh, again, anchor)
        return shift_mm <= synthesis.MAX_SHIFT_MM and turn_deg <= synthesis.MAX_TURN_DEG

    def _synthetic_peg_clouds(self, synthetic_peg: TactileFrame, background: TactileFrame):
        """The synthetic peg touch's height map and cloud (:meth:`peg_cloud`), the same for
        every estimate on one no-contact frame: computed once per background (the latest)."""
        key = hash(background.image.tobytes())
        cached = self._synthetic_peg
        if cached is None or cached[0] != key:
            raw = self.reconstructor.height_mm(
                synthetic_peg.image, background.image, synthetic_peg.mm_per_pixel
            )
            cached = (key, self.peg_cloud(raw, synthetic_peg))
            self._synthetic_peg = cached
        return cached[1]

    def _check_scale(self, *frames: TactileFrame) -> None:
        """Refuse frames whose pixel size is not the calibration's: its gradients were
        labelled at that scale, and every millimetre of the estimate depends on it."""
        if self.calibration is None:
            return
        want = self.calibration.mm_per_pixel
        for f in frames:
            if abs(f.mm_per_pixel - want) > 0.005 * want:
                raise EstimationError(
                    f"a {f.kind or 'background'} frame at {f.mm_per_pixel:g} mm/px, but the "
                    f"calibration {self.calibration_file} is for {want:g} mm/px"
                )

    def _check_domain(self, peg: TactileFrame, hole: TactileFrame, background) -> None:
        """Refuse frames outside what the model was calibrated on, naming why."""
        if self.domain is None:
            return
        touches = []
        for frame in (peg, hole):
            image = frame.image
            if self.reconstructor.illumination_correction:
                image = match_illumination(image, background.image)  # as the model reads it
            touches.append((frame.kind or "touch", image))
        problems = domain_problems(self.domain, touches, background.image)
        if problems:
            unique = list(dict.fromkeys(problems))
            raise EstimationError("frames outside the calibration's domain: " + "; ".join(unique))

    def register(
        self,
        peg_h,
        hole_h,
        peg_pts,
        hole_pts,
        t0: float,
        method: str,
        hole_mm_per_pixel: float | None = None,
        peg_mm_per_pixel: float | None = None,
    ) -> Estimate:
        """Step 3: multi-start ICP of the filtered clouds into an :class:`Estimate`.

        With ``hole_mm_per_pixel`` (the hole frame's scale) it also tells whether the hole
        cloud reaches the edge of the hole map's view (``opening_cut_by_view``). With both
        scales, a rival that the part's symmetry does not allow and that scores within
        ``measure_margin`` is decided by measurement where the two disagree
        (:mod:`plugins.estimator.discriminate`), at its own landing and at the winner's, and
        so is each near twin the measurement can see (:meth:`_measurable_twins`) whatever ICP
        scored it; undecided, the estimate is ambiguous and names where a re-touch would see
        the difference (``retouch_at_mm``). An estimate of a cut opening of a part whose
        rotation rests on one small feature is ambiguous too unless the same measurement, all
        in view, rules out a turn of ``PINNED_TURN_DEG`` either way.
        """
        _require_points(peg_pts, hole_pts)
        grids = CloudGrids(peg_pts, hole_pts, self._pool)
        best, rival = self._registered(grids)
        anchor = peg_pts.mean(axis=0)
        transform, ratio = best.transform, best.inlier_ratio
        ambiguous = rival.margin < self.ambiguity_margin
        view = None
        if hole_mm_per_pixel is not None:
            view = filtering.view_bounds_mm(hole_h.shape, hole_mm_per_pixel)
        rival_turn = _turn_from(transform, rival.transform)
        evidence = retouch_at = masks = None
        if peg_mm_per_pixel and hole_mm_per_pixel:
            masks = self._masks(peg_h, peg_mm_per_pixel, hole_h, hole_mm_per_pixel, grids)
            transform = self._turned_by_outline(transform, masks, anchor)
        if masks is not None and (rival.close or self._measurable_twins(hole_mm_per_pixel)):
            settled = self._settle_close_rivals(transform, rival.close, masks, peg_pts, view)
            transform, undecided, evidence, turn, retouch_at = settled
            ambiguous = undecided if rival.close else ambiguous or undecided
            rival_turn = turn if rival.close or turn is not None else rival_turn
        cut = view is not None and filtering.reaches_view_border(hole_pts, view)
        if cut and self.recipe.symmetry.round and not self.outline_places_cut:
            transform = shift_in_view(
                peg_pts, hole_pts, cKDTree(hole_pts), transform, view, ROUND_CUT_INSET_MM
            )
        if masks is not None and not cut and self.lands_midway_in_view:
            transform = self._landed_in_view(transform, masks, anchor)
        if cut and masks is not None:
            transform, doubt = self._settled_cut(transform, masks, peg_pts, view, ambiguous)
            if doubt is not None:  # what the view left of the opening does not pin the turn
                ambiguous, rival_turn, evidence, retouch_at = True, *doubt
        if transform is not best.transform:
            ratio = self._ratio(transform, grids)
        if self.recipe.symmetry.round:  # a round part has no rotation to estimate
            transform = canonical_round(transform, anchor)
        return Estimate(
            T_sp_sh=transform,
            confidence=float(ratio),
            inlier_ratio=float(ratio),
            margin=float(rival.margin),
            ambiguous=bool(ambiguous),
            method=method,
            elapsed_s=time.perf_counter() - t0,
            peg_points_mm=peg_pts,
            hole_points_mm=hole_pts,
            peg_height_mm=peg_h,
            hole_height_mm=hole_h,
            rival_turn_deg=rival_turn,
            evidence=evidence,
            retouch_at_mm=retouch_at,
            opening_cut_by_view=bool(cut),
        )

    def _registered(self, grids: CloudGrids):
        """Multi-start ICP of the clouds (:func:`multi_start_icp`) and the winner's margin to
        its best rival (:func:`margin_to_rival`): (best hypothesis, rival)."""
        proc = self.recipe.process
        hyps = multi_start_icp(
            grids.peg_points,
            grids.hole_points,
            proc.icp_init_step_deg,
            proc.icp_max_iterations,
            proc.icp_inlier_distance_mm,
            grids=grids,
        )
        rival = margin_to_rival(
            hyps,
            grids,
            proc.icp_inlier_distance_mm,
            max(0.5, 5 * proc.icp_inlier_distance_mm),
            self.recipe.symmetry,
            close_margin=self.measure_margin,
        )
        return hyps[0], rival

    def _contenders(
        self, transform: SE2, measured: SE2, close_rivals, masks, anchor
    ) -> tuple[list, list]:
        """The placements the winner ``transform`` is measured against: each close rival at
        its own best landing and turned as it is at the winner's, and each near twin of the
        winner as measured (``measured``), less those that place the part as the winner does.
        Returns (contenders, the ones that are ICP's rivals at their own landing)."""
        # each placement is measured at its own best landing (the outline fit's): ICP's can
        # be off by half a millimetre when part of the opening is weak near the view's edge,
        # and a comparison would then measure the offset, not the turn. A rival the fit brings
        # onto the winner was a ripple of ICP, not a rival.
        own = [self._outline_refined(r, masks) for _, r in close_rivals]
        # a rival's turn is measured at the winner's landing too: ICP may land a forbidden
        # turn where the opening is weak (near the view's edge) and it then loses on the
        # landing, not on the turn. A near twin is measured there whatever ICP scored it:
        # ICP can land it so badly that it scores beyond the margin (an RJ45 turned half round
        # at the view's edge, 0.175 below the winner, development poses)
        landed = [
            self._turned_at_landing(transform, _turn_from(transform, r), masks, anchor) for r in own
        ]
        twins = self._measurable_twins(masks.hole_mm_per_pixel)
        landed += [self._near_twin_of(measured, t, masks, anchor) for t in twins]

        def differs(r: SE2) -> bool:
            return not _same_placement(r, transform, anchor, self.recipe.symmetry)

        return [r for r in own + landed if differs(r)], [r for r in own if differs(r)]

    def _settle_close_rivals(self, transform: SE2, close_rivals, masks, peg_pts, view):
        """Decide between the winner and the rivals that scored within the ambiguity margin,
        and the part's near twins, by measurement where they disagree; returns (transform,
        undecided, evidence, rival_turn_deg or None, retouch_at_mm)."""
        anchor = peg_pts.mean(axis=0)
        measured = self._outline_refined(transform, masks)
        close, own = self._contenders(transform, measured, close_rivals, masks, anchor)
        decision = self._decide(measured, close, masks, peg_pts)
        kept = decision.winner is measured  # the winner keeps ICP's landing and the fit's turn
        loser = transform if not kept else None
        winner = transform if kept else decision.winner
        rival_turn, retouch_at = None, None
        if decision.undecided is not None:
            rival_turn = wrap_deg(decision.undecided.theta_deg - winner.theta_deg)
            if decision.where_mm is not None and view is not None:
                retouch_at = discriminate.retouch_centre(
                    winner.apply(anchor[None])[0], decision.where_mm, view
                )
        elif loser is not None:  # the measurement turned the estimate: name what it left
            rival_turn = wrap_deg(loser.theta_deg - winner.theta_deg)
        elif own:
            rival_turn = wrap_deg(own[0].theta_deg - winner.theta_deg)
        undecided = decision.undecided is not None
        return winner, undecided, decision.evidence, rival_turn, retouch_at
