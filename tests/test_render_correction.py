"""Render and compare (plugins/estimator/synthesis.py): the pipeline's own displacement at an
estimate, found on the touch rendered there, is taken off where the forward model describes
the sensor, and only there. Rendered poses are development poses (never the grid) on noise
seeds other than the development runs'."""

from __future__ import annotations

import numpy as np
import pytest

from bench.datasets import POSE_SETS, touch_dataset
from bench.other_sensor import transformed_dataset
from cell.contracts import PluginContext, TactileFrame
from cell.geometry import SE2, pose_error
from cell.symmetry import Symmetry
from cell.touch_policy import retouch_reason
from plugins.estimator import synthesis
from plugins.estimator.touch2insert import Touch2InsertEstimator
from plugins.sensor.noise import NoiseModel
from plugins.sensor.taxim_sensor import MM_PER_PIXEL, no_contact_image
from tests.conftest import MINI_HALF_VIEW_MM


@pytest.mark.parametrize("bias", [SE2(0.08, -0.05, 0.6), SE2(-0.2, 0.1, -1.5)])
def test_a_displacement_the_pipeline_repeats_is_taken_off(bias):
    """If the pipeline moves every touch by ``bias`` (in the peg's frame), the estimate and
    its re-estimate undo it exactly; moved in the sensor's frame, to first order."""
    truth = SE2(1.3, -2.1, 47.0)
    estimate = truth @ bias
    corrected = synthesis.displacement_taken_off(estimate, estimate @ bias)
    assert np.allclose(corrected.as_matrix(), truth.as_matrix(), atol=1e-9)
    estimate = bias @ truth  # moved in the sensor's frame instead
    corrected = synthesis.displacement_taken_off(estimate, bias @ estimate)
    trans, rot = pose_error(corrected, truth, Symmetry(order=1))
    assert trans < 0.02 and rot < 0.05, (trans, rot)


def test_displacement_reads_the_shift_at_the_anchor_and_the_turn():
    anchor = np.array([0.5, -0.25])
    a = SE2(1.0, 2.0, 10.0)
    b = a @ SE2(0.3, 0.4, 0.0)
    shift, turn = synthesis.displacement(a, b, anchor)
    assert shift == pytest.approx(0.5) and turn == pytest.approx(0.0, abs=1e-9)
    _, turn = synthesis.displacement(a, SE2(1.0, 2.0, -175.0), anchor)
    assert turn == pytest.approx(175.0)


def test_the_forward_model_describes_the_simulated_mini_and_not_another_sensor(recipes):
    model = synthesis.ForwardModel(recipes["rca"])
    clean = no_contact_image()
    for seed in (3, 4):  # the simulated Mini at its noise and at ten times its drift
        for noise in ((1.0, 0.01, 0.01), (4.0, 0.1, 0.01)):
            seen = NoiseModel(*noise, np.random.default_rng(seed)).apply(clean)
            frame = TactileFrame(seen, MM_PER_PIXEL, 0.0)
            assert model.mismatch(frame) < synthesis.BACKGROUND_MISMATCH_MAX, noise
    other = transformed_dataset(touch_dataset(recipes["rca"], [SE2()], 5)).background()
    assert model.mismatch(other) > 2 * synthesis.BACKGROUND_MISMATCH_MAX
    smaller = TactileFrame(clean[:200, :300], MM_PER_PIXEL, 0.0)
    assert model.mismatch(smaller) == float("inf")


#: RCA in view (random 77 no. 44: the CNN's ring comes out to one side, 0.10-0.20 mm off)
RCA_IN_VIEW = POSE_SETS["random"](77, 48)[44]


def _rca(recipe, seed: int, correction: bool, other_sensor: bool = False):
    ds = touch_dataset(recipe, [RCA_IN_VIEW], seed)
    if other_sensor:
        ds = transformed_dataset(ds)
    params = {"render_correction": correction, "domain_gate": not other_sensor}
    estimator = Touch2InsertEstimator(params, PluginContext(recipe, 0))
    peg, hole = ds.frames(0)
    return estimator.estimate(peg, hole, ds.background())


def test_rendered_rca_touches_land_closer_with_their_displacement_taken_off(recipes):
    """Over three noise seeds: none lands farther, and the mean error drops by a third."""
    recipe = recipes["rca"]
    before, after = [], []
    for seed in (91, 92, 93):
        plain = _rca(recipe, seed, correction=False)
        corrected = _rca(recipe, seed, correction=True)
        assert plain.pipeline_shift_mm is None and corrected.pipeline_shift_mm is not None
        assert corrected.as_dict()["pipeline_shift_mm"] == corrected.pipeline_shift_mm
        before.append(pose_error(plain.T_sp_sh, RCA_IN_VIEW, recipe.symmetry)[0])
        after.append(pose_error(corrected.T_sp_sh, RCA_IN_VIEW, recipe.symmetry)[0])
    assert all(a <= b for a, b in zip(after, before, strict=True)), (before, after)
    assert np.mean(after) < (2 / 3) * np.mean(before), (before, after)


def test_no_displacement_is_taken_off_on_a_sensor_the_model_does_not_describe(recipes):
    est = _rca(recipes["rca"], 91, correction=True, other_sensor=True)
    assert est.pipeline_shift_mm is None


def test_health_says_whether_the_render_correction_is_on(recipes):
    for on in (True, False):
        params = {"render_correction": on}
        estimator = Touch2InsertEstimator(params, PluginContext(recipes["rca"], 0))
        assert estimator.health()["render_correction"] == ("on" if on else "off")


def test_a_turn_is_taken_off_only_where_it_explains_the_observation_better():
    """Two hypotheses, each rendered and estimated: the correction's turn wins only if its
    answer comes clearly nearer the observed turn; a tie keeps the estimate's own turn."""
    est = SE2(1.0, -0.5, 120.0)
    back = SE2(1.0, -0.5, 121.5)  # the touch rendered at the estimate: turned 1.5° more
    assert synthesis.turn_explained(est, back, SE2(1.0, -0.5, 120.2))
    assert synthesis.turn_explained(est, back, SE2(1.0, -0.5, 119.4))
    assert not synthesis.turn_explained(est, back, SE2(1.0, -0.5, 118.6))  # 1.4° vs 1.5°
    assert not synthesis.turn_explained(est, back, SE2(1.0, -0.5, 118.5))  # a tie
    assert not synthesis.turn_explained(est, back, SE2(1.0, -0.5, 116.0))
    assert synthesis.turn_explained(SE2(0, 0, 179.5), SE2(0, 0, -178.0), SE2(0, 0, 179.9))


def _m12_estimates(recipes, answer_at):
    """M12 (``reversal_touch``) at a development pose, estimated without the correction and
    with it, the pipeline's answer on a rendered touch replaced by ``answer_at(T_s_hole,
    real answer, calls so far)``; with the placements it was asked about."""
    recipe = recipes["m12_a"]
    assert recipe.reversal_touch
    ds = touch_dataset(recipe, [POSE_SETS["random"](77, 48)[3]], 91)
    frames = (*ds.frames(0), ds.background())
    plain = Touch2InsertEstimator({"render_correction": False}, PluginContext(recipe, 0))
    plain = plain.estimate(*frames)
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    answer, asked = estimator._pipeline_answer, []

    def replaced(T_s_hole, est, *rest):
        asked.append(T_s_hole)
        return answer_at(T_s_hole, answer(T_s_hole, est, *rest), len(asked))

    estimator._pipeline_answer = replaced
    return plain, estimator.estimate(*frames), asked


def test_a_displacement_that_repeats_at_the_correction_takes_the_turn_off(recipes):
    """The pipeline made to turn every touch 1.5° (and shift it 0.05 mm): the touch rendered
    at the correction comes back at the observation, so the turn is taken off with the shift."""
    bias = SE2(0.05, 0.0, 1.5)
    plain, est, asked = _m12_estimates(recipes, lambda T, _real, _n: T @ bias)
    assert len(asked) == 2  # at the estimate, then at its correction
    assert np.allclose(est.T_sp_sh.as_matrix(), (plain.T_sp_sh @ bias.inverse()).as_matrix())
    anchor = plain.peg_points_mm.mean(axis=0)
    shift_mm, turn_deg = synthesis.displacement(plain.T_sp_sh, plain.T_sp_sh @ bias, anchor)
    assert est.pipeline_shift_mm == pytest.approx(shift_mm) and turn_deg == pytest.approx(1.5)


def test_a_displacement_that_jumps_at_the_correction_keeps_the_turn(recipes):
    """The pipeline made to turn the touch at the estimate 1.5° but none at its correction:
    a turn read off one small feature that jumps with the placement. The landing moves, the
    turn read off the key stays."""
    bias = SE2(0.05, 0.0, 1.5)
    plain, est, asked = _m12_estimates(recipes, lambda T, _r, n: T @ bias if n == 1 else T)
    assert len(asked) == 2
    assert est.T_sp_sh.theta_deg == plain.T_sp_sh.theta_deg
    landed = [e.T_sp_sh.apply(e.peg_points_mm.mean(axis=0)[None])[0] for e in (plain, est)]
    moved = float(np.hypot(*(landed[1] - landed[0])))
    assert moved == pytest.approx(est.pipeline_shift_mm, rel=0.05) and moved > 0.04


def test_the_synthetic_peg_is_reconstructed_once_per_background_and_changes_nothing(recipes):
    """The drawing's peg touch is the same for every estimate on one no-contact frame: its
    cloud is computed on the first and reused, and the second estimate is what a fresh
    estimator gives."""
    recipe = recipes["rca"]
    poses = POSE_SETS["random"](77, 48)[44:46]
    ds = touch_dataset(recipe, poses, 94)
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    estimator.reconstructor.prepare(ds.background().image)  # here, before the spy
    model = estimator.reconstructor.model
    predict, calls = model.predict, []

    def spy(image, background):
        calls[-1] += 1
        return predict(image, background)

    model.predict = spy
    for i in range(2):
        calls.append(0)
        warm = estimator.estimate(*ds.frames(i), ds.background())
    # the peg, the hole, the synthetic peg and hole; then without the synthetic peg
    assert calls == [4, 3], calls
    fresh = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    again = fresh.estimate(*ds.frames(1), ds.background())
    assert np.array_equal(warm.T_sp_sh.as_matrix(), again.T_sp_sh.as_matrix())
    assert warm.pipeline_shift_mm == again.pipeline_shift_mm


def test_a_cut_estimate_whose_correction_is_not_reproduced_is_left_in_doubt(recipes):
    """An opening cut by the view: the touch rendered at the corrected estimate must come
    back near the observed estimate; made to come back 1 mm away, the estimate stays as it
    was and becomes ambiguous about its landing, to be touched again centred there."""
    recipe = recipes["rj45"]
    pose = SE2(3.6, -3.5, 57.0)  # a corner: development pose set far from the grid's
    ds = touch_dataset(recipe, [pose], 95)
    frames = (*ds.frames(0), ds.background())
    plain = Touch2InsertEstimator({"render_correction": False}, PluginContext(recipe, 0))
    plain = plain.estimate(*frames)
    assert plain.opening_cut_by_view and not plain.ambiguous
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    answer, asked = estimator._pipeline_answer, []

    def jumps(T_s_hole, est, *rest):
        asked.append(T_s_hole)
        got = answer(T_s_hole, est, *rest)
        return got if len(asked) == 1 else got @ SE2(1.0, 0.0, 0.0)

    estimator._pipeline_answer = jumps
    est = estimator.estimate(*frames)
    assert len(asked) == 2  # at the estimate, then at its correction
    assert est.ambiguous and est.rival_turn_deg == 0.0 and est.pipeline_shift_mm is None
    assert np.array_equal(est.T_sp_sh.as_matrix(), plain.T_sp_sh.as_matrix())
    landed = plain.T_sp_sh.apply(plain.peg_points_mm.mean(axis=0)[None])[0]
    assert np.allclose(est.retouch_at_mm, landed)
    why, insertable = retouch_reason(est, recipe.process, MINI_HALF_VIEW_MM)
    assert "another placement" in why and not insertable
    estimator._pipeline_answer = answer  # not made to jump: reproduced, corrected
    est = estimator.estimate(*frames)
    assert not est.ambiguous and est.pipeline_shift_mm is not None


def test_an_estimate_in_view_is_corrected_without_the_check(recipes):
    """The check costs a render and an estimate; an opening in view is not checked."""
    recipe = recipes["rca"]
    ds = touch_dataset(recipe, [RCA_IN_VIEW], 91)
    estimator = Touch2InsertEstimator({}, PluginContext(recipe, 0))
    answer, asked = estimator._pipeline_answer, []

    def counted(*args):
        asked.append(args[0])
        return answer(*args)

    estimator._pipeline_answer = counted
    est = estimator.estimate(*ds.frames(0), ds.background())
    assert not est.opening_cut_by_view and est.pipeline_shift_mm is not None
    assert len(asked) == 1
