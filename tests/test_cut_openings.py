"""Development poses (never the benchmark grid) where the feature that decides a part's turn
lies at or beyond the view's edge: the estimate is right, or ambiguous (the cell re-touches
where the feature is and never inserts on it as it stands), never confidently turned. The
noise seeds are not the development runs', so the verdicts hold beyond one noise draw.

The mechanism tests (a turn left unpinned, a half turn measured at the winner's landing, a
near twin beyond the margin) read these poses through the one-sided Poisson border, whose
lost wall at the view's edge leaves the evidence as those mechanisms met it; with the
default border (adjoint for these parts) most of them come out right, which the
right-or-refused test checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from bench.datasets import POSE_SETS, touch_dataset
from bench.evaluation import t2i_estimator
from cell.contracts import PluginContext
from cell.errors import PluginError
from cell.geometry import SE2, pose_error
from cell.touch_policy import retouch_reason
from plugins.estimator import boundary_fit
from plugins.estimator.registration import shift_in_view
from plugins.estimator.touch2insert import Touch2InsertEstimator, turned_about_landing
from tests.conftest import MINI_HALF_VIEW_MM


def _estimate(recipe, pose: SE2, seed: int, border: str = "auto", correction: bool = True):
    """The estimate of one rendered pose; a mechanism test turns the render correction off
    (plugins/estimator/synthesis.py), which would otherwise mend some of what it checks."""
    ds = touch_dataset(recipe, [pose], seed)
    peg, hole = ds.frames(0)
    params = {"poisson_border": border, "render_correction": correction}
    estimator = Touch2InsertEstimator(params, PluginContext(recipe, 0))
    return estimator.estimate(peg, hole, ds.background())


EDGE_LATTICE = POSE_SETS["edge-lattice"](81, 48)
RANDOM = POSE_SETS["random"](77, 48)

#: development poses (never the grid) where a deciding feature lies at or beyond the view's
#: edge, each with what went wrong there before (noise seeds other than the development
#: run's, so a verdict holds beyond one noise draw)
HARD_POSES = {
    # M12 edge-lattice 44: the key half seen at the edge; unpinned, 5°+ off (stop 34)
    "m12 key half seen, seed 82": ("m12_a", EDGE_LATTICE[44], 82),
    "m12 key half seen, seed 83": ("m12_a", EDGE_LATTICE[44], 83),
    # M12 edge-lattice 5: the key's disagreement ran over the inset, 5.8° off at conf 0.96
    "m12 key over the inset, seed 86": ("m12_a", EDGE_LATTICE[5], 86),
    # RJ45 edge-lattice 36: a half turn ICP landed badly, read at the wrong landing
    "rj45 half turn landed badly, seed 82": ("rj45", EDGE_LATTICE[36], 82),
    "rj45 half turn landed badly, seed 83": ("rj45", EDGE_LATTICE[36], 83),
    # RJ45 turned 90°, the latch notch unfilled: the true pose 0.15 below the turn on ICP
    "rj45 near twin beyond the margin, seed 82": ("rj45", SE2(-0.92, -0.99, 90.0), 82),
    "rj45 near twin beyond the margin, seed 83": ("rj45", SE2(-0.92, -0.99, 90.0), 83),
    # RJ45 wall on the view's edge: integrated as a ramp, 4.5 mm off (refused, conf 0.57)
    "rj45 wall on the view's edge, seed 82": ("rj45", SE2(-0.92, -0.99, 270.0), 82),
    # RJ45 latch slot 0.9 mm from the edge: the ratio preferred the half turn by 0.05
    "rj45 latch slot at the edge, seed 86": ("rj45", SE2(-2.35, -1.96, 0.0), 86),
    # HDMI random 42: turned 180° and refused on the development run
    "hdmi half turn, seed 82": ("hdmi_a", RANDOM[42], 82),
}


@pytest.mark.parametrize("case", sorted(HARD_POSES))
def test_a_pose_whose_deciding_feature_the_view_cuts_is_estimated_right_or_refused(recipes, case):
    """Never confidently wrong: within 0.5 mm and 5° (modulo the part's symmetry), or not
    insertable as it stands (refused with a reason; an ambiguous one names the rival turn and
    where to touch again)."""
    name, pose, seed = HARD_POSES[case]
    recipe = recipes[name]
    est = _estimate(recipe, pose, seed)
    trans, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    why, may_insert = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    if trans <= 0.5 and rot <= 5.0:
        return
    assert not may_insert and why, (trans, rot, why)  # refused, saying why
    if est.ambiguous:  # a rival it could not rule out: named, with where to touch again
        assert est.rival_turn_deg is not None and est.retouch_at_mm is not None


@pytest.mark.parametrize("seed", [82, 83])
def test_a_keyed_round_part_whose_key_is_half_seen_at_the_view_edge_is_ambiguous(recipes, seed):
    recipe = recipes["m12_a"]
    pose = EDGE_LATTICE[44]
    est = _estimate(recipe, pose, seed, "one-sided", correction=False)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 5.0  # the cut left the turn unpinned
    assert est.ambiguous and abs(est.rival_turn_deg) == 10.0
    assert est.retouch_at_mm is not None
    why, may_insert = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    assert why.startswith("ambiguous") and not may_insert


def test_a_turn_is_not_pinned_by_a_key_whose_disagreement_runs_over_the_view_edge(recipes):
    """Edge-lattice pose 5 (an M12 3.0 mm left and 3.9 mm down, its key at the bottom edge),
    noise seed 86: the half of the key in view read as the 10° turn's, 5.8° off at
    confidence 0.96, when only the measurement was asked."""
    recipe = recipes["m12_a"]
    pose = EDGE_LATTICE[5]
    est = _estimate(recipe, pose, 86, "one-sided", correction=False)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 5.0
    assert est.ambiguous and abs(est.rival_turn_deg) == 10.0 and est.evidence is None
    assert est.retouch_at_mm is not None


@pytest.mark.parametrize("seed", [82, 83])
def test_a_half_turn_that_icp_landed_badly_is_measured_at_the_winners_landing(recipes, seed):
    recipe = recipes["rj45"]
    pose = EDGE_LATTICE[36]
    est = _estimate(recipe, pose, seed, "one-sided", correction=False)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 170.0  # turned: the touch cannot tell
    assert est.ambiguous and abs(abs(est.rival_turn_deg) - 180.0) < 5.0
    _, may_insert = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    assert not may_insert


@pytest.mark.parametrize("seed", [82, 83])
def test_a_near_twin_that_icp_scored_beyond_the_margin_is_still_measured(recipes, seed):
    """A development pose (not of the grid): an RJ45 jack turned 90°, its opening running
    off the view's bottom edge, with the latch notch the gel does not fill. ICP's best
    placement is the forbidden half turn and its true pose scores 0.15–0.17 below."""
    recipe = recipes["rj45"]
    pose = SE2(-0.92, -0.99, 90.0)
    est = _estimate(recipe, pose, seed, "one-sided", correction=False)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert rot > 170.0 and est.margin > 0.1  # turned, and ICP's rival beyond the margin
    assert est.ambiguous and abs(abs(est.rival_turn_deg) - 180.0) < 5.0
    _, may_insert = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    assert not may_insert


def test_the_rj45_wall_on_the_views_edge_is_kept_by_the_default_border(recipes):
    """An RJ45 opening is placed by its outline, so the default border is the adjoint one,
    which keeps the flux of the wall the view's edge cuts
    (:func:`plugins.estimator.poisson.divergence`); the one-sided border puts this pose
    4.5 mm off (refused, confidence 0.57)."""
    _, pose, seed = HARD_POSES["rj45 wall on the view's edge, seed 82"]
    recipe = recipes["rj45"]
    est = _estimate(recipe, pose, seed)
    trans, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert trans < 0.3 and rot < 1.0 and est.confidence > 0.9
    one_sided = _estimate(recipe, pose, seed, "one-sided", correction=False)
    assert pose_error(one_sided.T_sp_sh, pose, recipe.symmetry)[0] > 2.0
    assert one_sided.confidence < recipe.process.min_confidence
    with pytest.raises(PluginError, match="poisson_border"):
        Touch2InsertEstimator({"poisson_border": "mirror"}, PluginContext(recipe, 0))


@pytest.mark.parametrize(
    "name,border",
    [("rj45", "adjoint"), ("hdmi_a", "adjoint"), ("m12_a", "adjoint"), ("usb_b", "adjoint"),
     ("hex_bit", "adjoint"), ("square_drive", "adjoint"), ("rca", "one-sided"),
     ("usb_c", "one-sided"), ("lightning", "one-sided"), ("audio_jack", "one-sided")],
)  # fmt: skip
def test_the_default_border_is_adjoint_where_an_outline_places_the_cut_opening(
    recipes, name, border
):
    """Adjoint for a part with a turn to estimate whose cut opening is placed by its
    outline; one-sided for a narrow opening placed by ICP and for a round part (the audio
    jack's opening is placed by its outline, yet round). The same parts, and only they, land
    an opening in view halfway between ICP and its outline."""
    recipe = recipes[name]
    auto = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    assert auto.reconstructor.poisson_border == border
    assert auto.lands_midway_in_view == (border == "adjoint")
    if name != "audio_jack":
        assert auto.outline_places_cut == (border == "adjoint")
    assert auto.health()["poisson_border"] == border
    for choice in ("one-sided", "adjoint"):  # a stencil named in the params is used as is
        chosen = Touch2InsertEstimator({"poisson_border": choice}, PluginContext(recipe, 0))
        assert chosen.reconstructor.poisson_border == choice


def test_a_turn_about_the_landing_keeps_where_the_part_lands():
    start, anchor = SE2(1.5, -2.0, 30.0), np.array([0.4, 0.7])
    turned = turned_about_landing(start, anchor, 180.0)
    assert np.allclose(turned.apply(anchor[None]), start.apply(anchor[None]))
    assert abs(((turned.theta_deg - start.theta_deg) % 360.0) - 180.0) < 1e-9


def test_a_cut_opening_pulled_further_than_two_mm_is_still_placed_by_its_outline(recipes):
    """A development pose (not of the grid, whose offsets are whole millimetres): an HDMI
    receptacle turned 90° and 4.03 mm off centre runs 4 mm beyond the view; ICP pulls the
    peg cloud 2.0 mm toward what is left in view."""
    recipe = recipes["hdmi_a"]
    pose = SE2(-1.29, 4.03, 90.0)
    ds = touch_dataset(recipe, [pose], 82)
    peg, hole = ds.frames(0)
    est = t2i_estimator(recipe, "cnn").estimate(peg, hole, ds.background())
    trans, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and trans < 0.3 and rot < 1.0


def test_a_round_cut_opening_placed_by_icp_lands_on_what_the_view_shows(recipes, monkeypatch):
    """An RCA socket 3.9 mm off centre toward the view's bottom edge (development pose
    edge-lattice 81 no. 5, another noise seed): its ring runs 1 mm beyond the view and the
    integration bends what is left near the edge. ICP of the whole peg cloud lands the part
    0.6 mm toward the view's centre; matched only 3 mm inside the view it lands on the
    pin and the arc in view."""
    import plugins.estimator.touch2insert as t2i

    recipe, pose = recipes["rca"], EDGE_LATTICE[5]
    est = _estimate(recipe, pose, 82, correction=False)
    assert est.opening_cut_by_view and pose_error(est.T_sp_sh, pose, recipe.symmetry)[0] < 0.1
    monkeypatch.setattr(t2i, "ROUND_CUT_INSET_MM", 1e9)  # no peg point inside: ICP's landing
    whole = _estimate(recipe, pose, 82, correction=False)
    assert pose_error(whole.T_sp_sh, pose, recipe.symmetry)[0] > 0.4


def _ring(centre: tuple[float, float], outer: float, inner: float, seed: int) -> np.ndarray:
    """A filled ring of 3000 seeded random points (mm): no lattice for ICP to snap onto."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(inner**2, outer**2, 3000))
    a = rng.uniform(0.0, 2 * np.pi, 3000)
    return np.column_stack([r * np.cos(a), r * np.sin(a)]) + np.asarray(centre)


def test_the_shift_in_view_matches_only_peg_points_inside_the_inset():
    """A ring cut by the view's bottom edge whose last 2 mm are bent inward (as the
    integration bends a cut wall): matched 3 mm inside the view, the peg ring lands on the
    true centre from ICP's pulled landing (matched up to the edge it does not); with too
    few points inside, the start is kept."""
    view = (-9.4, 9.4, -7.0, 7.0)
    hole = _ring((0.0, -5.5), 4.0, 3.0, 1)
    hole = hole[hole[:, 1] > view[2]]
    bent = hole[:, 1] < view[2] + 2.0
    hole[bent, 1] += 0.3
    peg = _ring((0.0, 0.0), 4.0, 3.0, 2)
    start = SE2(0.1, -5.0, 0.0)  # pulled toward the view's centre
    moved = shift_in_view(peg, hole, cKDTree(hole), start, view, 3.0)
    assert abs(moved.x_mm) < 0.02 and abs(moved.y_mm + 5.5) < 0.03 and moved.theta_deg == 0.0
    edge_too = shift_in_view(peg, hole, cKDTree(hole), start, view, 0.0)
    assert abs(edge_too.y_mm + 5.5) > 0.1  # the bent edge pulls the ring inward
    assert shift_in_view(peg, hole, cKDTree(hole), start, view, 6.9) is start


def _slot(length_mm: float) -> tuple[np.ndarray, boundary_fit.DistanceField]:
    """A ``length_mm`` × 4 mm slot centred on a 240 × 320 touch: the peg outline (mm) and
    the distance field of the hole's opening mask."""
    t = np.linspace(-1.0, 1.0, 400)
    half = length_mm / 2
    walls = [np.column_stack([half * t, np.full_like(t, s)]) for s in (-2.0, 2.0)]
    ends = [np.column_stack([np.full_like(t, s), 2.0 * t]) for s in (-half, half)]
    h, w, mpp = 240, 320, 0.059
    ys, xs = np.mgrid[0:h, 0:w]
    x, y = (xs - (w - 1) / 2) * mpp, (ys - (h - 1) / 2) * mpp
    mask = (np.abs(x) <= half) & (np.abs(y) <= 2.0)
    return np.concatenate(walls + ends), boundary_fit.DistanceField.of(mask, mpp)


def test_parallel_walls_alone_do_not_pin_a_landing_and_a_whole_outline_does():
    """The pinning share of a slot's outline: its walls and ends in view, the landing is
    pinned both ways; longer than the view, only its walls are seen, and it may slide
    along them."""
    whole = boundary_fit.pinning_share(*_slot(12.0), SE2())
    beyond = boundary_fit.pinning_share(*_slot(30.0), SE2())
    assert whole > 0.15 and beyond < 0.01
    outline, field = _slot(12.0)
    assert np.isnan(boundary_fit.pinning_share(outline, field, SE2(40.0, 0.0, 0.0)))


#: a DE-9 trial (docs/trials/de9.yaml) pose, random 501 no. 14: its trapezoid cut at the
#: view's edge, the walls left in view nearly parallel; it slid 0.79 mm, confidence 0.91
DE9_SLID = SE2(-2.3737, 1.9994, 229.798)


@pytest.mark.parametrize("seed", [82, 84])
def test_a_cut_opening_whose_walls_in_view_do_not_pin_it_is_ambiguous(seed, monkeypatch):
    """Before the pinning check, a confident estimate that only the cut made wrong; now
    ambiguous, touched again centred on where it landed, and never inserted on as it is."""
    import plugins.estimator.touch2insert as t2i
    from cell.recipe import load_recipe
    from tests.conftest import ROOT

    recipe = load_recipe(ROOT / "docs" / "trials" / "de9.yaml")
    est = _estimate(recipe, DE9_SLID, seed)
    trans, _ = pose_error(est.T_sp_sh, DE9_SLID, recipe.symmetry)
    assert est.opening_cut_by_view and trans > 0.5 and est.confidence > 0.9
    why, may_insert = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    assert est.ambiguous and not may_insert and "another placement" in why, why
    landed = est.T_sp_sh.apply(est.peg_points_mm.mean(axis=0)[None])[0]
    assert np.allclose(est.retouch_at_mm, landed)
    monkeypatch.setattr(t2i, "SLIDE_PINNED_SHARE", 0.0)  # the check off: confidently wrong
    assert not _estimate(recipe, DE9_SLID, seed).ambiguous
