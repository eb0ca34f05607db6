"""An opening cut by the view whose deciding feature is half seen: the estimate is ambiguous
(the cell re-touches where the feature is, and never inserts on it as it stands), not
confidently turned. Poses are of the edge-lattice development set (never the benchmark grid);
the noise seeds are not the development run's, so the verdicts hold beyond one noise draw."""

from __future__ import annotations

import numpy as np
import pytest

from bench.datasets import POSE_SETS, touch_dataset
from bench.evaluation import t2i_estimator
from cell.geometry import SE2, pose_error
from cell.touch_policy import retouch_reason
from plugins.estimator.touch2insert import turned_about_landing


def _estimate(recipe, index: int, seed: int):
    pose = POSE_SETS["edge-lattice"](81, 48)[index]
    ds = touch_dataset(recipe, [pose], seed)
    peg, hole = ds.frames(0)
    return pose, t2i_estimator(recipe, "cnn").estimate(peg, hole, ds.background())


@pytest.mark.parametrize("seed", [82, 83])
def test_a_keyed_round_part_whose_key_is_half_seen_at_the_view_edge_is_ambiguous(recipes, seed):
    recipe = recipes["m12_a"]
    pose, est = _estimate(recipe, 44, seed)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 5.0  # the cut left the turn unpinned
    assert est.ambiguous and abs(est.rival_turn_deg) == 10.0
    assert est.retouch_at_mm is not None
    why, may_insert = retouch_reason(est, recipe.process)
    assert why.startswith("ambiguous") and not may_insert


def test_a_turn_is_not_pinned_by_a_key_whose_disagreement_runs_over_the_view_edge(recipes):
    """Edge-lattice pose 5 (an M12 3.0 mm left and 3.9 mm down, its key at the bottom edge),
    noise seed 86: the half of the key in view read as the 10° turn's, 5.8° off at
    confidence 0.96, when only the measurement was asked."""
    recipe = recipes["m12_a"]
    pose, est = _estimate(recipe, 5, 86)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 5.0
    assert est.ambiguous and abs(est.rival_turn_deg) == 10.0 and est.evidence is None
    assert est.retouch_at_mm is not None


@pytest.mark.parametrize("seed", [82, 83])
def test_a_half_turn_that_icp_landed_badly_is_measured_at_the_winners_landing(recipes, seed):
    recipe = recipes["rj45"]
    pose, est = _estimate(recipe, 36, seed)
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert est.opening_cut_by_view and rot > 170.0  # turned: the touch cannot tell
    assert est.ambiguous and abs(abs(est.rival_turn_deg) - 180.0) < 5.0
    _, may_insert = retouch_reason(est, recipe.process)
    assert not may_insert


@pytest.mark.parametrize("seed", [82, 83])
def test_a_near_twin_that_icp_scored_beyond_the_margin_is_still_measured(recipes, seed):
    """A development pose (not of the grid): an RJ45 jack turned 90°, its opening running
    off the view's bottom edge, with the latch notch the gel does not fill. ICP's best
    placement is the forbidden half turn and its true pose scores 0.15–0.17 below."""
    recipe = recipes["rj45"]
    pose = SE2(-0.92, -0.99, 90.0)
    ds = touch_dataset(recipe, [pose], seed)
    peg, hole = ds.frames(0)
    est = t2i_estimator(recipe, "cnn").estimate(peg, hole, ds.background())
    _, rot = pose_error(est.T_sp_sh, pose, recipe.symmetry)
    assert rot > 170.0 and est.margin > 0.1  # turned, and ICP's rival beyond the margin
    assert est.ambiguous and abs(abs(est.rival_turn_deg) - 180.0) < 5.0
    _, may_insert = retouch_reason(est, recipe.process)
    assert not may_insert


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
