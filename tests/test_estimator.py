"""Touch2Insert on rendered peg/hole pairs, and its building blocks on known inputs."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cell.contracts import PluginContext, TactileFrame
from cell.errors import EstimationError, PluginError
from cell.geometry import SE2, pose_error, rounded_rectangle, wrap_deg
from cell.symmetry import Symmetry
from plugins.estimator import boundary_fit, filtering, photometric
from plugins.estimator.oracle import OracleEstimator
from plugins.estimator.poisson import PoissonSolver
from plugins.estimator.registration import (
    CloudGrids,
    GridNearest,
    Hypothesis,
    icp_2d,
    inlier_ratio,
    margin_to_rival,
    multi_start_icp,
    same_placements,
)
from plugins.estimator.touch2insert import Touch2InsertEstimator
from plugins.sensor.heightmap import part_height_map, pixel_grid_mm
from plugins.sensor.noise import NoiseModel
from plugins.sensor.taxim_sensor import MM_PER_PIXEL, no_contact_image, render

SHAPE = (240, 320)


def test_poisson_solver_recovers_a_smooth_surface():
    rows, cols = np.mgrid[0:240, 0:320]
    z = 20 * np.exp(-((cols - 140) ** 2 + (rows - 110) ** 2) / (2 * 30**2))
    gy, gx = np.gradient(z)
    rec = PoissonSolver(240, 320).solve(gx, gy)
    assert np.abs((rec - rec.mean()) - (z - z.mean())).max() < 0.2  # of a 20 px bump


def test_the_adjoint_border_keeps_a_wall_that_the_edge_of_the_view_cuts():
    rows, cols = np.mgrid[0:240, 0:320]

    def step(x):
        return 1.0 / (1.0 + np.exp(-x))

    # a 10 px deep opening whose far wall lies on the view's top edge (a cut opening)
    z = 10 * step((cols - 100) / 2) * step((220 - cols) / 2) * step((180 - rows) / 2)
    z = z * step((rows - 1) / 2)
    gy, gx = np.gradient(z)
    rec = PoissonSolver(240, 320, border="adjoint").solve(gx, gy)
    assert np.abs((rec - rec.mean()) - (z - z.mean())).max() < 0.5
    assert np.ptp(rec[20:170, 120:200]) < 0.5  # flat across the opening: no ramp
    one_sided = PoissonSolver(240, 320).solve(gx, gy)  # the default drops the wall's flux
    assert np.ptp(one_sided[20:170, 120:200]) > 5.0
    with pytest.raises(ValueError, match="unknown border 'mirror'; known: \\('one-sided'"):
        PoissonSolver(8, 8, border="mirror")
    from plugins.estimator import poisson, settings

    assert settings.POISSON_BORDERS == poisson.BORDERS  # the param offers what the solver has


def test_training_integration_matches_the_estimators_poisson_solver(rng):
    import torch

    from plugins.estimator.height_loss import height_l1, integrate

    g = rng.normal(size=(2, 48, 64))
    ref = PoissonSolver(48, 64).solve(g[0], g[1])
    out = integrate(torch.from_numpy(g[None]))[0].numpy()
    assert np.abs(out - ref).max() < 1e-9 * np.abs(ref).max()
    same = torch.from_numpy(g[None])
    assert float(height_l1(same, same)) == 0.0


def test_icp_recovers_a_known_transform(rng):
    shape = rounded_rectangle(6.0, 2.0, 0.5)
    import shapely

    pts = rng.uniform([-3, -1], [3, 1], (3000, 2))
    pts = pts[shapely.contains_xy(shape, pts[:, 0], pts[:, 1])]
    truth = SE2(1.3, -0.7, 63.0)
    hyps = multi_start_icp(pts, truth.apply(pts), 10.0, 50, 0.05)
    trans, rot = pose_error(hyps[0].transform, truth, Symmetry(2))
    assert trans < 1e-3 and rot < 1e-2


def _filled(shape, rng, n=3000):
    import shapely

    x0, y0, x1, y1 = shape.bounds
    pts = rng.uniform([x0, y0], [x1, y1], (n, 2))
    return pts[shapely.contains_xy(shape, pts[:, 0], pts[:, 1])]


def test_a_symmetric_twin_is_the_same_placement_and_a_slide_is_not(rng):
    peg = _filled(rounded_rectangle(6.0, 2.0, 0.5), rng)
    tree = cKDTree(peg)
    centre = peg.mean(axis=0)
    moves = [SE2(0.0, 0.0, 180.0), SE2(0.5, 0.0, 0.0), SE2(0.0, 0.0, 90.0), SE2(0.02, 0, 0)]
    placed = np.stack([m.apply(peg) for m in moves])
    anchors = np.stack([m.apply(centre[None])[0] for m in moves])
    same = same_placements(tree, placed, (centre, anchors), 0.1)
    assert same.tolist() == [True, False, False, True]


def test_margin_skips_symmetric_twins_and_finds_an_equally_good_other_placement(rng):
    peg = _filled(rounded_rectangle(6.0, 2.0, 0.5), rng)
    at_a, at_b = SE2(0.3, -2.0, 20.0), SE2(0.3, 2.5, 20.0)
    twin_a = at_a @ SE2(*peg.mean(axis=0), 180.0) @ SE2(*-peg.mean(axis=0), 0.0)
    across_a = at_a @ SE2(*peg.mean(axis=0), 90.0) @ SE2(*-peg.mean(axis=0), 0.0)
    holes = np.vstack([at_a.apply(peg), at_b.apply(peg)])  # two identical openings

    def hyps(*transforms):
        return [
            Hypothesis(t, inlier_ratio(t.apply(peg), holes, cKDTree(holes), 0.1), 0.0, 0.0)
            for t in transforms
        ]

    grids, half_turn = CloudGrids(peg, holes), Symmetry(2)
    # the twin covers the same place, so the rival is the placement across the opening
    clear = margin_to_rival(hyps(at_a, twin_a, across_a), grids, 0.1, 0.5, half_turn)
    assert clear.margin > 0.2
    # the other opening is as good a placement: no margin
    assert margin_to_rival(hyps(at_a, twin_a, at_b), grids, 0.1, 0.5, half_turn).margin < 0.01


def test_a_half_turn_the_drawing_forbids_is_a_rival_not_a_twin(rng):
    peg = _filled(rounded_rectangle(6.0, 2.0, 0.5), rng)
    at_a = SE2(0.3, -2.0, 20.0)
    twin_a = at_a @ SE2(*peg.mean(axis=0), 180.0) @ SE2(*-peg.mean(axis=0), 0.0)
    holes = at_a.apply(peg)
    hyps = [
        Hypothesis(t, inlier_ratio(t.apply(peg), holes, cKDTree(holes), 0.1), 0.0, 0.0)
        for t in (at_a, twin_a)
    ]
    grids = CloudGrids(peg, holes)
    assert margin_to_rival(hyps, grids, 0.1, 0.5, Symmetry(2)).transform is None
    rival = margin_to_rival(hyps, grids, 0.1, 0.5, Symmetry(1))
    assert rival.margin < 0.05  # a symmetric cloud: the forbidden half turn fits as well
    assert abs(abs(wrap_deg(rival.transform.theta_deg - at_a.theta_deg)) - 180.0) < 2.0


def test_accelerated_icp_converges_in_fewer_iterations():
    import shapely

    rng = np.random.default_rng(0)  # a draw whose plain ICP converges (not every one does)
    shape = rounded_rectangle(8.0, 2.4, 1.0)
    pts = rng.uniform([-4, -1.2], [4, 1.2], (2000, 2))
    peg = pts[shapely.contains_xy(shape, pts[:, 0], pts[:, 1])]
    truth = SE2(0.3, -0.2, 2.0)
    hole = truth.apply(peg)

    class CountingTree:
        def __init__(self, points):
            self.tree, self.queries = cKDTree(points), 0

        def query(self, x):
            self.queries += 1
            return self.tree.query(x)

    queries = {}
    for gain in (1.0, 5.0):
        tree = CountingTree(hole)
        m, _ = icp_2d(peg, hole, tree, np.eye(3), 500, 1e-9, gain)
        trans, rot = pose_error(SE2.from_matrix(m), truth, Symmetry(2))
        assert trans < 1e-6 and rot < 1e-5
        queries[gain] = tree.queries
    assert queries[5.0] < 0.7 * queries[1.0]


def test_grid_nearest_finds_the_nearest_point_to_within_a_cell(rng):
    pts = rng.uniform([-4.0, -1.5], [4.0, 1.5], (1500, 2))
    grid = GridNearest(pts, cell_mm=0.02)
    queries = rng.uniform([-5.0, -2.5], [5.0, 2.5], (5000, 2))
    exact, _ = cKDTree(pts).query(queries)
    found, idx = grid.query(queries)
    assert np.allclose(found, np.linalg.norm(queries - pts[idx], axis=1))
    assert (found - exact).max() < 2 * 0.02  # the cell of the query, and of the point
    assert np.mean(found - exact < 1e-9) > 0.85  # most are the very nearest


def test_plateau_threshold_cuts_a_tilted_face_evenly(rng):
    # a 4 × 1.2 mm face whose reconstructed height tilts from 0.25 to 0.75 mm, soft walls
    mpp = 0.05
    xy = pixel_grid_mm(120, 160, mpp).reshape(120, 160, 2)
    inside = np.clip((0.6 - np.abs(xy[..., 1])) / 0.15, 0, 1) * np.clip(
        (2.0 - np.abs(xy[..., 0])) / 0.15, 0, 1
    )
    height = inside * (0.5 + 0.125 * xy[..., 0]) + rng.normal(0, 0.01, (120, 160))
    fixed = filtering.points_above(height, mpp, 0.3)
    plateau = filtering.points_above(
        height, mpp, filtering.plateau_threshold(height, mpp, 0.6, 0.8, 0.1)
    )
    assert fixed[:, 0].mean() > 0.15  # the fixed cut eats into the low end
    assert abs(plateau[:, 0].mean()) < 0.05 and abs(plateau[:, 1].mean()) < 0.02
    assert np.ptp(plateau[:, 0]) > 3.5  # and the face is kept end to end


def test_grid_subsample_keeps_one_mean_point_per_occupied_cell(rng):
    pts = rng.uniform(-2.0, 2.0, (4000, 2))
    out = filtering.grid_subsample(pts, 0.5)
    cells = np.floor(pts / 0.5).astype(int)
    expected = {
        tuple(c): pts[(cells == c).all(axis=1)].mean(axis=0) for c in np.unique(cells, axis=0)
    }
    assert len(out) == len(expected) == 64
    for p in out:
        assert np.allclose(p, expected[tuple(np.floor(p / 0.5).astype(int))])


def test_fill_enclosed_fills_a_rings_void_but_not_an_open_notch(rng):
    cell = 0.12
    grid = (np.stack(np.meshgrid(np.arange(-20, 20), np.arange(-10, 10)), -1).reshape(-1, 2)
            + 0.5) * cell  # fmt: skip
    ring = grid[(np.abs(grid[:, 0]) > 1.0) | (np.abs(grid[:, 1]) > 0.5)]  # a void inside
    filled = filtering.fill_enclosed(ring, cell)
    assert len(filled) == len(grid)
    assert {tuple(np.round(p / cell - 0.5)) for p in filled} == {
        tuple(np.round(p / cell - 0.5)) for p in grid
    }
    notch = grid[~((grid[:, 0] > 0.5) & (np.abs(grid[:, 1]) < 0.5))]  # open to one side
    assert len(filtering.fill_enclosed(notch, cell)) == len(notch)


def test_a_plugs_mouth_does_not_lower_the_per_pixel_models_confidence(recipes):
    """USB-C's plug is a shell round a mouth (the tongue slot): its touch is a ring, the
    receptacle's opening is solid. Filled as the recipe's outline is, the per-pixel models
    are as sure of a centred touch as the recipe asks (before: 0.45–0.55, below 0.6)."""
    from bench.datasets import touch_dataset

    recipe = recipes["usb_c"]
    ds = touch_dataset(recipe, [SE2(0.3, -0.2, 30.0), SE2(-0.5, 0.4, 120.0)], 77)
    bg = ds.background()
    for model in ("mlp", "lut"):
        est = Touch2InsertEstimator({"gradient_model": model}, PluginContext(recipe, 0))
        for i in range(2):
            found = est.estimate(*ds.frames(i), bg)
            trans, _ = pose_error(found.T_sp_sh, ds.poses[i], recipe.symmetry)
            assert found.confidence >= recipe.process.min_confidence and trans < 0.3


def test_points_above_is_the_thresholded_pixel_cloud(rng):
    h = rng.normal(size=(24, 32))
    full = filtering.threshold_points(filtering.height_to_points(h, 0.05), 0.5)
    assert np.array_equal(filtering.points_above(h, 0.05, 0.5), full)


def test_fast_dbscan_partitions_a_cloud_as_sklearn_does(rng):
    from sklearn.cluster import DBSCAN

    grid = np.stack(np.meshgrid(np.arange(0, 4, 0.12), np.arange(0, 3, 0.12)), -1).reshape(-1, 2)
    blob = grid[np.hypot(grid[:, 0] - 1.0, grid[:, 1] - 1.5) < 0.8]
    ring = grid[np.abs(np.hypot(grid[:, 0] - 3.0, grid[:, 1] - 1.5) - 0.6) < 0.15]
    specks = rng.uniform(0, 4, (30, 2))
    pts = np.vstack([blob, ring, specks]) + rng.normal(0, 0.01, (len(blob) + len(ring) + 30, 2))
    ours = filtering.dbscan_labels(pts, 0.2, 6)
    theirs = DBSCAN(eps=0.2, min_samples=6).fit(pts).labels_
    assert np.array_equal(ours < 0, theirs < 0)
    pairs = set(zip(ours[ours >= 0], theirs[theirs >= 0], strict=True))
    assert len(pairs) == len(set(theirs[theirs >= 0])) >= 2  # the same clusters, renamed


def test_background_removal_drops_the_largest_hull_cluster(rng):
    blob = rng.normal(0, 0.1, (200, 2))
    ring_angle = rng.uniform(0, 2 * np.pi, 600)
    ring = np.column_stack([5 * np.cos(ring_angle), 5 * np.sin(ring_angle)])
    kept, labels = filtering.remove_background(np.vstack([blob, ring]), 0.5, 5)
    assert len(np.unique(labels[labels >= 0])) == 2
    assert np.abs(kept).max() < 1.0  # only the central blob survives


def test_a_speck_inside_the_view_does_not_replace_an_opening_cut_by_the_border(rng):
    view = (-9.0, 9.0, -7.0, 7.0)
    opening = np.column_stack([rng.uniform(-1.0, 1.0, 600), rng.uniform(4.0, 7.0, 600)])
    speck = rng.normal([2.0, -3.0], 0.03, (7, 2))
    cloud = np.vstack([opening, speck])
    fooled, _ = filtering.remove_background(cloud, 0.3, 3, view)
    assert len(fooled) == 7  # without a minimum size the speck is "the" inner cluster
    kept, _ = filtering.remove_background(cloud, 0.3, 3, view, min_points=60)
    assert len(kept) == 600 and kept[:, 1].min() >= 4.0


def _frames(recipe, T_s_p, T_s_h, seed):
    noise = NoiseModel(1.0, 0.01, 0.01, np.random.default_rng(seed))
    bg = TactileFrame(noise.apply(no_contact_image()), MM_PER_PIXEL, 0.0)
    frames = []
    for kind, pose in (("peg", T_s_p), ("hole", T_s_h)):
        img, _, _ = render(part_height_map(recipe, kind, pose, SHAPE, MM_PER_PIXEL), 0.8)
        frames.append(TactileFrame(noise.apply(img), MM_PER_PIXEL, 0.0, kind))
    return frames[0], frames[1], bg


@pytest.mark.parametrize("name", ["usb_c", "lightning", "audio_jack"])
def test_estimate_on_rendered_pairs_is_at_least_as_good_as_the_paper(recipes, name):
    recipe = recipes[name]
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    rng = np.random.default_rng([11, len(name)])  # development poses, not the benchmark grid
    for _ in range(2):
        T_s_p = SE2(*rng.uniform(-0.3, 0.3, 2), 0.0)
        T_s_h = SE2(*rng.uniform(-3.0, 3.0, 2), rng.uniform(0, 360))
        peg, hole, bg = _frames(recipe, T_s_p, T_s_h, 3)
        est = estimator.estimate(peg, hole, bg)
        trans, rot = pose_error(est.T_sp_sh, T_s_h @ T_s_p.inverse(), recipe.symmetry)
        assert trans < 1.0 and rot < 5.0, f"{name}: {trans:.3f} mm {rot:.2f} deg"
        assert 0.0 <= est.confidence <= 1.0 and est.confidence >= recipe.process.min_confidence


def test_an_opening_run_out_of_the_view_is_flagged_and_a_centred_one_is_not(recipes):
    recipe = recipes["usb_c"]
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    # the receptacle stands across the view's short side, 0.6 mm of its length outside
    peg, hole, bg = _frames(recipe, SE2(), SE2(0.5, -3.5, 90.0), 7)
    cut = estimator.estimate(peg, hole, bg)
    assert cut.opening_cut_by_view
    centre = cut.hole_centre_mm()
    assert np.hypot(centre[0] - 0.5, centre[1] + 3.5) < 0.6  # the whole opening's centre
    peg, hole, bg = _frames(recipe, SE2(), SE2(0.5, -1.0, 90.0), 7)
    assert not estimator.estimate(peg, hole, bg).opening_cut_by_view


def test_only_an_opening_wide_enough_for_one_bulge_offset_is_placed_by_its_outline():
    from shapely.geometry import Point, box

    assert boundary_fit.mostly_wide(box(0, 0, 10, 4))  # 4 mm wide: an HDMI receptacle
    assert not boundary_fit.mostly_wide(box(0, 0, 10, 2.7))  # a USB-C slot pinches
    groove = Point(0, 0).buffer(4.2).difference(Point(0, 0).buffer(3.1))
    assert not boundary_fit.mostly_wide(groove.union(Point(0, 0).buffer(1.8)))  # an RCA socket
    assert not boundary_fit.mostly_wide(box(0, 0, 0, 0))  # no area: nothing to fit


def test_an_opening_cut_by_the_view_is_placed_by_its_outline_not_pulled_into_the_view(recipes):
    """A third of the HDMI receptacle runs out of the view: ICP's filled clouds would pull
    the whole peg cloud toward what is left in view (1.2 mm off on this development pose);
    the outline inside the view places it."""
    recipe = recipes["hdmi_a"]
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    truth = SE2(-0.28, -3.6, 240.3)
    peg, hole, bg = _frames(recipe, SE2(), truth, 5)
    est = estimator.estimate(peg, hole, bg)
    assert est.opening_cut_by_view
    trans, rot = pose_error(est.T_sp_sh, truth, recipe.symmetry)
    assert trans < 0.3 and rot < 1.5, f"{trans:.3f} mm {rot:.2f} deg"


def test_precision_param_picks_the_cnn_arithmetic_and_rejects_what_cannot_run(recipes):
    recipe = recipes["usb_c"]
    default = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    assert default.health()["precision"] == default.reconstructor.model.precision == "float32"
    fast = Touch2InsertEstimator({"precision": "bfloat16"}, PluginContext(recipe, 0))
    assert fast.reconstructor.model.precision == "bfloat16"
    mlp = Touch2InsertEstimator({"gradient_model": "mlp"}, PluginContext(recipe, 0))
    assert mlp.precision == "float32"
    with pytest.raises(PluginError, match="bfloat16 is for"):
        Touch2InsertEstimator(
            {"gradient_model": "mlp", "precision": "bfloat16"}, PluginContext(recipe, 0)
        )
    with pytest.raises(PluginError, match="precision: Input should be 'float32' or"):
        Touch2InsertEstimator({"precision": "half"}, PluginContext(recipe, 0))


def test_parallel_reconstruction_gives_the_sequential_estimate(recipes):
    recipe = recipes["usb_c"]
    peg, hole, bg = _frames(recipe, SE2(0.1, -0.1, 0.0), SE2(1.5, -2.0, 35.0), 5)
    one = Touch2InsertEstimator({"threads": 1}, PluginContext(recipe, 0)).estimate(peg, hole, bg)
    two = Touch2InsertEstimator({"threads": 2}, PluginContext(recipe, 0)).estimate(peg, hole, bg)
    assert np.allclose(one.T_sp_sh.as_matrix(), two.T_sp_sh.as_matrix(), atol=1e-4)
    assert np.array_equal(one.hole_points_mm.shape, two.hole_points_mm.shape)
    with pytest.raises(PluginError, match="threads: Input should be greater than or equal to 1"):
        Touch2InsertEstimator({"threads": 0}, PluginContext(recipe, 0))


def test_prepared_background_is_not_reconstructed_again_and_changes_nothing(recipes):
    recipe = recipes["usb_c"]
    peg, hole, bg = _frames(recipe, SE2(0.1, -0.1, 0.0), SE2(1.5, -2.0, 35.0), 5)
    plain = Touch2InsertEstimator({}, PluginContext(recipe, 0)).estimate(peg, hole, bg)
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    model = estimator.reconstructor.model
    seen = []
    predict = model.predict

    def spy(image, background):
        seen.append((image is background, threading.current_thread() is threading.main_thread()))
        return predict(image, background)

    model.predict = spy
    estimator.prepare(bg)  # on the worker pool
    prepared = estimator.estimate(peg, hole, bg)
    # the background once, on a worker; the peg on a worker, the hole here (then the
    # touch rendered at the estimate, on the same background: plugins/estimator/synthesis.py)
    assert seen[0] == (True, False) and sorted(seen[1:3]) == [(False, False), (False, True)]
    assert not any(is_background for is_background, _ in seen[1:])
    assert np.array_equal(prepared.T_sp_sh.as_matrix(), plain.T_sp_sh.as_matrix())
    # a frame that cannot be a background fails the estimate it is given to, named; a
    # failed prepare() does not fail an estimate on another background
    bad = TactileFrame(np.full((8, 8, 3), (200, 100, 50), np.uint8), MM_PER_PIXEL, 0.0)
    estimator.prepare(bad)
    again = estimator.estimate(peg, hole, bg)
    assert np.array_equal(again.T_sp_sh.as_matrix(), plain.T_sp_sh.as_matrix())
    estimator.prepare(bad)
    with pytest.raises(EstimationError, match="differ in shape"):
        estimator.estimate(peg, hole, bad)


def test_illumination_matching_recovers_each_channels_gain_and_refuses_what_is_not_a_match():
    rng = np.random.default_rng(21)
    noise = NoiseModel(1.0, 0.0, 0.0, np.random.default_rng(22))
    background = noise.apply(no_contact_image())
    touched = background.copy()
    touched[60:120, 100:200] = rng.integers(0, 255, (60, 100, 3))  # a textured minority
    gain = np.array([1.04, 0.97, 1.02], np.float32)
    drifted = np.clip(touched * gain + 0.5, 0, 255).astype(np.uint8)
    assert np.allclose(photometric.channel_gains(drifted, background), gain, atol=0.003)
    matched = photometric.match_illumination(drifted, background)
    flat = np.ones(background.shape[:2], bool)
    flat[60:120, 100:200] = False
    assert np.abs(matched[flat].astype(float) - background[flat]).mean() < 1.5
    assert photometric.match_illumination(background, background) is background
    with pytest.raises(EstimationError, match="too dark"):
        photometric.channel_gains(drifted, np.zeros_like(background))
    dimmed = (background * np.float32(0.3) + 0.5).astype(np.uint8)  # an LED failed
    with pytest.raises(EstimationError, match=r"0\.3\d× as bright as its background in channel 0"):
        photometric.channel_gains(dimmed, background)


def test_a_brightness_drift_between_background_and_touches_is_corrected(recipes):
    """Measured on the heights, where the correction acts: an estimate of this USB-C pose
    has two near-equal ICP landings 0.3 mm apart, and which one wins does not say whether
    the drift was corrected."""
    recipe = recipes["usb_c"]
    peg, hole, bg = _frames(recipe, SE2(0.1, -0.1, 0.0), SE2(1.5, -2.0, 35.0), 5)

    def drifted(frame, gain):
        image = np.clip(frame.image * np.float32(gain) + 0.5, 0, 255).astype(np.uint8)
        return TactileFrame(image, frame.mm_per_pixel, 0.0, frame.kind)

    corrected = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    assert corrected.health()["illumination_correction"] is True
    raw = Touch2InsertEstimator({"illumination_correction": False}, PluginContext(recipe, 0))
    assert raw.health()["illumination_correction"] is False
    for frame, gain in ((peg, [1.04, 0.97, 1.03]), (hole, [0.96, 1.03, 0.98])):
        off = []
        for est in (corrected, raw):
            rec, mpp = est.reconstructor, frame.mm_per_pixel
            clean = rec.height_mm(frame.image, bg.image, mpp)
            off.append(np.abs(rec.height_mm(drifted(frame, gain).image, bg.image, mpp) - clean))
        # read as captured, the drift is taken for slope: 0.08-0.11 mm mean here, 0.01 corrected
        assert off[0].mean() < 0.02 and off[1].mean() > 5 * off[0].mean()
    with pytest.raises(PluginError, match="illumination_correction: Input should be a valid bool"):
        Touch2InsertEstimator({"illumination_correction": "yes"}, PluginContext(recipe, 0))


def test_estimator_without_contact_raises_saying_why(recipes):
    recipe = recipes["usb_c"]
    bg = TactileFrame(no_contact_image(), MM_PER_PIXEL, 0.0)
    untouched = TactileFrame(bg.image, MM_PER_PIXEL, 0.0, "peg")
    gated = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    assert gated.health()["domain_gate"] == "on"  # the shipped weights have an identity
    with pytest.raises(EstimationError, match="the peg frame's strongest difference 0 grey"):
        gated.estimate(untouched, untouched, bg)
    ungated = Touch2InsertEstimator({"domain_gate": False}, PluginContext(recipe, 0))
    with pytest.raises(EstimationError, match="peg points"):
        ungated.estimate(untouched, untouched, bg)


def test_estimator_rejects_unknown_params(recipes):
    with pytest.raises(PluginError, match="gradient_modle: unknown param; did you mean"):
        Touch2InsertEstimator({"gradient_modle": "mlp"}, PluginContext(recipes["usb_c"], 0))


@pytest.mark.parametrize(
    "params, message",
    [
        ({"threshold": "relative"}, "threshold: Input should be 'plateau' or 'fixed'"),
        ({"plateau_fraction": 1.5}, "plateau_fraction: Input should be less than 1"),
        ({"plateau_radius_mm": 0}, "plateau_radius_mm: Input should be greater than 0"),
        ({"height_floor_mm": -0.1}, "height_floor_mm: .*greater than or equal to 0"),
        ({"subsample_mm": "fine"}, "subsample_mm: Input should be a valid number.*'fine'"),
        ({"ambiguity_margin": float("nan")}, "ambiguity_margin: .*got nan"),
        ({"level_sigma_mm": -2}, "level_sigma_mm: Input should be greater than 0"),
        ({"threads": 0}, "threads: Input should be greater than or equal to 1"),
        ({"measure_margin": 0.01}, "measure_margin 0.01 is below ambiguity_margin 0.03"),
        ({"precision": "bfloat16", "gradient_model": "lut"}, "bfloat16 is for"),
    ],
)
def test_estimator_rejects_a_bad_numeric_or_threshold_setting(recipes, params, message):
    with pytest.raises(PluginError, match=message):
        Touch2InsertEstimator(params, PluginContext(recipes["usb_c"], 0))


def test_oracle_refuses_frames_without_simulator_truth(recipes):
    oracle = OracleEstimator({}, PluginContext(recipes["usb_c"], 0))
    assert oracle.is_oracle
    bg = TactileFrame(np.zeros((240, 320, 3), np.uint8), MM_PER_PIXEL, 0.0)
    with pytest.raises(EstimationError, match="ground truth"):
        oracle.estimate(bg, bg, None)


@pytest.mark.parametrize("name", ["hdmi_a", "usb_b"])
def test_an_asymmetric_part_is_estimated_the_right_way_round_or_refused(recipes, name):
    """Never confidently wrong: each estimate the cell would insert on is within 0.5 mm and
    5° of the truth, never the half turn the drawing forbids; an undecidable one is refused
    (ambiguous, naming the rival's turn)."""
    from cell.touch_policy import retouch_reason
    from tests.conftest import MINI_HALF_VIEW_MM

    recipe = recipes[name]
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    rng = np.random.default_rng([12, len(name)])  # development poses, not the benchmark grid
    decided = 0
    for half_turn in (0.0, 180.0):
        T_s_h = SE2(*rng.uniform(-1.0, 1.0, 2), rng.uniform(0, 360) + half_turn)
        peg, hole, bg = _frames(recipe, SE2(), T_s_h, 4)
        est = estimator.estimate(peg, hole, bg)
        trans, rot = pose_error(est.T_sp_sh, T_s_h, recipe.symmetry)
        if est.ambiguous:  # refused: it names the turn it could not rule out
            assert est.rival_turn_deg is not None and abs(abs(est.rival_turn_deg) - 180) < 15
            assert retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)[0].startswith("ambiguous")
            continue
        assert rot < 5.0, f"{name}: turned {rot:.2f}° ({est})"  # never the forbidden turn
        if not est.opening_cut_by_view:  # inserted on as it stands: within the fit
            assert retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)[0] == ""
            assert trans < 0.5, f"{name}: {trans:.3f} mm"
        decided += est.evidence is not None
    assert decided >= 1  # the measurement, not the score, decided at least one of them


def test_a_forbidden_half_turn_ahead_on_the_ratio_is_measured_and_refused_if_undecided(recipes):
    """A development pose (not the grid) where the RJ45's latch slot lies 0.9 mm from the
    view's edge and the hole cloud loses it: the inlier ratio prefers the half turn by about
    0.05, beyond the ambiguity margin. Scored alone it is inserted on, turned; measured where
    the two disagree it is refused, naming the turn and where to touch again. Read through
    the one-sided Poisson border, which loses the slot; the default (adjoint for an RJ45)
    keeps it, and the ratio alone gets the turn right (test_cut_openings' hard poses)."""
    from bench.datasets import touch_dataset

    recipe = recipes["rj45"]
    truth = SE2(-2.35, -1.96, 0.0)
    ds = touch_dataset(recipe, [truth], 86)
    peg, hole = ds.frames(0)
    one_sided = {"poisson_border": "one-sided"}
    by_ratio = Touch2InsertEstimator(
        {**one_sided, "measure_margin": 0.03}, PluginContext(recipe, 0)
    )
    est = by_ratio.estimate(peg, hole, ds.background())
    assert not est.ambiguous and est.margin > 0.03
    assert pose_error(est.T_sp_sh, truth, recipe.symmetry)[1] > 170  # confidently turned
    measured = Touch2InsertEstimator(one_sided, PluginContext(recipe, 0))
    est = measured.estimate(peg, hole, ds.background())
    if not est.ambiguous:
        assert pose_error(est.T_sp_sh, truth, recipe.symmetry)[1] < 5.0
        return
    assert abs(abs(est.rival_turn_deg) - 180) < 15 and est.retouch_at_mm is not None
