"""The reversal touch: which parts need it, how two touches are fused, and the cell doing it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely import affinity
from shapely.geometry import Point, Polygon, box

from cell.contracts import Estimate
from cell.geometry import SE2
from cell.logs.read import read_log
from cell.logs.replay import replay_log
from cell.reversal import (
    LEVER_RATIO,
    disagreement,
    fuse_placements,
    needs_reversal,
    reversal_pose,
    rotational_lever_mm,
)
from cell.runner import Runner
from cell.symmetry import Symmetry
from cell.touch_policy import TouchState, max_hole_touches, next_step
from tests.conftest import CONNECTORS, SIM_CELL


def _regular(n: int, radius: float = 3.0) -> Polygon:
    a = np.radians(np.arange(n) * 360.0 / n)
    return Polygon(np.column_stack([radius * np.cos(a), radius * np.sin(a)]))


@pytest.mark.parametrize("n", [3, 4, 6, 8])
def test_a_regular_polygons_lever_is_half_the_sine_of_its_half_angle_times_its_radius(n):
    lever, radius = rotational_lever_mm(_regular(n))
    assert radius == pytest.approx(3.0)
    assert lever / radius == pytest.approx(math.sin(math.pi / n) / 2.0, rel=1e-9)


def test_the_lever_does_not_depend_on_where_the_part_is_drawn():
    shape = box(-2.0, -1.0, 2.0, 1.0)
    moved = affinity.rotate(affinity.translate(shape, 3.0, -5.0), 33.0)
    assert rotational_lever_mm(moved)[0] == pytest.approx(rotational_lever_mm(shape)[0])


def test_a_circle_with_one_small_key_needs_the_reversal_and_polygons_do_not():
    keyed = Point(0, 0).buffer(4.0, quad_segs=64).difference(box(-0.7, -4.5, 0.7, -3.2))
    assert needs_reversal([keyed], Symmetry(1))
    assert not needs_reversal([Point(0, 0).buffer(4.0)], Symmetry(0))  # round: no rotation
    for n in (4, 6, 8):  # the most circle-like polygon a connector is drawn as
        assert rotational_lever_mm(_regular(n))[0] > LEVER_RATIO * 3.0
        assert not needs_reversal([_regular(n)], Symmetry(n))


def test_of_the_shipped_connectors_only_the_keyed_round_m12_needs_the_reversal(recipes):
    needing = sorted(name for name, r in recipes.items() if r.reversal_touch)
    assert needing == ["m12_a"]


def test_the_reversal_touch_is_centred_on_the_hole_and_turned_half_a_turn():
    pose = reversal_pose(np.array([1.5, -0.5]))
    assert (pose.x_mm, pose.y_mm) == (1.5, -0.5)
    assert abs(pose.theta_deg) == pytest.approx(180.0)


def test_fusing_two_placements_averages_turn_and_centre_whatever_the_frame_origin():
    centre = np.array([4.0, -2.0])  # the peg's centre in the peg-touch frame
    truth = SE2(10.0, 5.0, 30.0)

    def about_centre(turn_deg: float, shift: tuple[float, float]) -> SE2:
        # the truth turned by turn_deg about the peg's centre, then shifted
        c = truth.apply(centre[None])[0]
        turned = SE2(0.0, 0.0, truth.theta_deg + turn_deg)
        t = c + np.asarray(shift) - turned.apply(centre[None])[0]
        return SE2(float(t[0]), float(t[1]), turned.theta_deg)

    first, second = about_centre(2.0, (0.05, 0.0)), about_centre(-2.0, (-0.05, 0.02))
    fused, apart_mm, apart_deg = fuse_placements(first, second, centre, Symmetry(1))
    assert fused.theta_deg == pytest.approx(30.0)
    np.testing.assert_allclose(
        fused.apply(centre[None])[0], truth.apply(centre[None])[0] + [0.0, 0.01], atol=1e-9
    )
    assert apart_deg == pytest.approx(4.0) and apart_mm == pytest.approx(math.hypot(0.1, 0.02))


def test_fusing_takes_the_second_touch_to_the_nearest_symmetric_turn_of_the_first():
    first, second = SE2(0.0, 0.0, 10.0), SE2(0.0, 0.0, 10.0 + 180.0 + 1.0)
    fused, _, apart_deg = fuse_placements(first, second, np.zeros(2), Symmetry(2))
    assert fused.theta_deg == pytest.approx(10.5) and apart_deg == pytest.approx(1.0)
    fused, _, apart_deg = fuse_placements(first, second, np.zeros(2), Symmetry(1))
    assert apart_deg == pytest.approx(179.0)


def test_touches_that_disagree_beyond_the_bar_for_a_wrong_estimate_are_refused():
    assert disagreement(0.1, 3.0) == ""
    assert "6.0°" in disagreement(0.1, 6.0) and "one of them is wrong" in disagreement(0.1, 6.0)
    assert "0.70 mm" in disagreement(0.7, 1.0)


@pytest.fixture(scope="module")
def m12_cycle(tmp_path_factory):
    runner = Runner(
        CONNECTORS / "m12_a.yaml", SIM_CELL, seed=3, log_dir=tmp_path_factory.mktemp("m12")
    )
    return runner.run_cycle(1)  # development seed: a first touch trusted at once


def test_an_m12_cycle_confirms_its_estimate_with_a_turned_touch_and_inserts_on_the_mean(
    m12_cycle,
):
    result = m12_cycle
    assert result.outcome == "success" and result.retouches == 0
    log = read_log(result.log)
    frames = [m.json()["T_w_sh"] for m in log.topic("/cell/frames")]
    assert len(frames) == 2
    turn = (frames[1]["theta_deg"] - frames[0]["theta_deg"]) % 360.0
    assert turn == pytest.approx(180.0, abs=1e-6)
    estimates = [m.json() for m in log.topic("/cell/estimate")]
    assert [e["method"].endswith("+reversal") for e in estimates] == [False, False, True]
    # the fused turn in the world lies half way between the two touches' turns
    world = [
        (SE2(**f) @ SE2(**e["T_sp_sh"])).theta_deg
        for f, e in zip([frames[0], frames[1], frames[1]], estimates, strict=True)
    ]
    gap = (world[1] - world[0] + 180.0) % 360.0 - 180.0
    assert (world[2] - world[0] + 180.0) % 360.0 - 180.0 == pytest.approx(gap / 2.0, abs=1e-6)


def test_replaying_a_reversal_log_reproduces_the_fused_estimate(m12_cycle):
    replayed = replay_log(m12_cycle.log)
    assert replayed.identical, (replayed.logged, replayed.replayed)
    assert replayed.replayed["method"].endswith("+reversal")
    assert replayed.replayed_outcome == "success"


def _skewed_m12_runner(log_dir, skewed_calls: set[int]) -> Runner:
    """An m12_a cycle runner whose estimates number ``skewed_calls`` (1-based) come out 8° off."""
    runner = Runner(CONNECTORS / "m12_a.yaml", SIM_CELL, seed=3, log_dir=log_dir)
    estimate, calls = runner.estimator.estimate, []

    def skewed(peg, hole, background):
        est = estimate(peg, hole, background)
        calls.append(est)
        if len(calls) in skewed_calls:
            t = est.T_sp_sh
            est.T_sp_sh = SE2(t.x_mm, t.y_mm, t.theta_deg + 8.0)
        return est

    runner.estimator.estimate = skewed
    return runner


def _hole_touch_turns(log) -> list[float]:
    """Each logged hole touch's turn from the first (degrees, [0, 360))."""
    frames = [m.json()["T_w_sh"]["theta_deg"] for m in log.topic("/cell/frames")]
    return [round((t - frames[0]) % 360.0, 6) for t in frames]


@pytest.fixture(scope="module")
def m12_arbitrated_cycle(tmp_path_factory):
    runner = _skewed_m12_runner(tmp_path_factory.mktemp("m12-arbitrated"), {2})
    return runner.run_cycle(1)


def test_an_m12_cycle_whose_pair_disagrees_touches_a_second_pair_a_quarter_turn_round(
    m12_arbitrated_cycle,
):
    result = m12_arbitrated_cycle
    assert result.outcome == "success", result.cause
    log = read_log(result.log)
    assert _hole_touch_turns(log) == [0.0, 180.0, 270.0, 90.0]
    methods = [m.json()["method"] for m in log.topic("/cell/estimate")]
    assert [m.endswith("+reversal") for m in methods] == [False] * 4 + [True]
    lines = b" ".join(m.data for m in log.topic("/cell/log"))
    assert b"reversal touch disagrees" in lines and b"a quarter turn round" in lines


def test_replaying_an_arbitrated_log_fuses_the_second_pair(m12_arbitrated_cycle):
    replayed = replay_log(m12_arbitrated_cycle.log)
    assert replayed.identical, (replayed.logged, replayed.replayed)
    assert replayed.replayed_outcome == "success"


def test_an_m12_cycle_whose_two_pairs_both_disagree_aborts_before_inserting(tmp_path):
    result = _skewed_m12_runner(tmp_path, {2, 4}).run_cycle(1)
    assert result.outcome == "failed" and result.failed_state == "estimate"
    assert "reversal touch disagrees" in result.cause and "second reversal pair" in result.cause
    log = read_log(result.log)
    assert len(_hole_touch_turns(log)) == 4
    assert "stiffness_insert" not in [m.json()["dest"] for m in log.topic("/cell/state")]


def _estimate(theta_deg: float, ambiguous: bool = False) -> Estimate:
    peg = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    return Estimate(
        SE2(0.2, -0.1, theta_deg), 0.95, 0.9, 0.2, ambiguous, "t2i", 0.1, peg, peg.copy()
    )


def test_the_policy_reverses_a_trusted_m12_estimate_and_fuses_the_turned_one(recipes):
    m12, view = recipes["m12_a"], (9.0, 7.0)
    first = next_step(_estimate(30.0), SE2(), m12, view, TouchState())
    assert first.action == "reverse" and abs(first.touch_at.theta_deg) == pytest.approx(180.0)
    sensor = first.touch_at  # the turned touch's frame in the first's
    second_est = _estimate(0.0)  # chosen so that it places the peg 2° from the first
    second_est.T_sp_sh = sensor.inverse() @ SE2(0.2, -0.1, 32.0)
    second = next_step(second_est, sensor, m12, view, first.state)
    assert second.action == "insert" and second.estimate.method == "t2i+reversal"
    assert (sensor @ second.estimate.T_sp_sh).theta_deg == pytest.approx(31.0)
    assert second.state.reversal_tried and second.state.retouches == 0


def test_a_doubtful_reversal_touch_leaves_the_first_touchs_estimate_to_insert_on(recipes):
    m12, view = recipes["m12_a"], (9.0, 7.0)
    first = next_step(_estimate(30.0), SE2(), m12, view, TouchState())
    sensor = first.touch_at
    doubtful = next_step(_estimate(10.0, ambiguous=True), sensor, m12, view, first.state)
    assert doubtful.action == "insert" and "reversal touch doubtful" in doubtful.note
    assert doubtful.estimate.method == "t2i+reversal-doubtful"
    placed = sensor @ doubtful.estimate.T_sp_sh  # the first estimate, wherever it is expressed
    assert placed.theta_deg == pytest.approx(30.0)
    assert (placed.x_mm, placed.y_mm) == pytest.approx((0.2, -0.1))


def test_an_m12_re_touch_turns_the_sensor_and_a_usb_c_one_does_not(recipes):
    view = (9.0, 7.0)
    for name, turn in (("m12_a", 180.0), ("usb_c", 0.0)):
        step = next_step(_estimate(30.0, ambiguous=True), SE2(), recipes[name], view, TouchState())
        assert step.action == "retouch" and step.state.retouches == 1
        assert abs(step.touch_at.theta_deg) == pytest.approx(turn)
    trusted = next_step(_estimate(30.0), SE2(), recipes["usb_c"], view, TouchState())
    assert trusted.action == "insert" and trusted.note == ""


def _pair_disagreeing(m12, view):
    """The policy's steps through a first reversal pair whose turned touch is 8° off."""
    first = next_step(_estimate(30.0), SE2(), m12, view, TouchState())
    sensor = first.touch_at
    off = _estimate(0.0)
    off.T_sp_sh = sensor.inverse() @ SE2(0.2, -0.1, 38.0)
    return sensor, next_step(off, sensor, m12, view, first.state)


def test_a_disagreeing_pair_is_touched_again_a_quarter_turn_round_and_its_mean_inserted(recipes):
    m12, view = recipes["m12_a"], (9.0, 7.0)
    sensor, step = _pair_disagreeing(m12, view)
    assert step.action == "reverse" and step.state.disagreed and "8.0°" in step.note
    assert step.touch_at.theta_deg == pytest.approx(90.0)
    quarter = sensor @ step.touch_at  # the third touch's frame in the first's
    third_est = _estimate(0.0)
    third_est.T_sp_sh = quarter.inverse() @ SE2(0.2, -0.1, 31.0)
    third = next_step(third_est, quarter, m12, view, step.state)
    assert third.action == "reverse" and third.state.reversal_pairs == 2
    fourth_sensor = quarter @ third.touch_at
    fourth_est = _estimate(0.0)
    fourth_est.T_sp_sh = fourth_sensor.inverse() @ SE2(0.2, -0.1, 33.0)
    fourth = next_step(fourth_est, fourth_sensor, m12, view, third.state)
    assert fourth.action == "insert" and fourth.estimate.method == "t2i+reversal"
    assert (fourth_sensor @ fourth.estimate.T_sp_sh).theta_deg == pytest.approx(32.0)


def _second_pair_first_touch(m12, view):
    sensor, step = _pair_disagreeing(m12, view)
    quarter = sensor @ step.touch_at
    third_est = _estimate(0.0)
    third_est.T_sp_sh = quarter.inverse() @ SE2(0.2, -0.1, 31.0)
    third = next_step(third_est, quarter, m12, view, step.state)
    return quarter @ third.touch_at, third.state


def test_a_second_pair_that_disagrees_too_is_refused(recipes):
    m12, view = recipes["m12_a"], (9.0, 7.0)
    sensor, state = _second_pair_first_touch(m12, view)
    off = _estimate(0.0)
    off.T_sp_sh = sensor.inverse() @ SE2(0.2, -0.1, 39.0)
    step = next_step(off, sensor, m12, view, state)
    assert step.action == "refuse" and "second reversal pair" in step.note


def test_a_doubtful_turned_touch_of_the_second_pair_is_refused_not_outvoted(recipes):
    m12, view = recipes["m12_a"], (9.0, 7.0)
    sensor, state = _second_pair_first_touch(m12, view)
    step = next_step(_estimate(10.0, ambiguous=True), sensor, m12, view, state)
    assert step.action == "refuse" and "the first disagreed" in step.note


def test_the_longest_path_through_the_policy_touches_as_often_as_its_bound(recipes):
    """Doubtful until the retries are spent, then two reversal pairs that both disagree."""
    m12, view = recipes["m12_a"], (9.0, 7.0)
    state, sensor, touches, step = TouchState(), SE2(), 1, None
    for _ in range(m12.process.retouch_retries):
        step = next_step(_estimate(30.0, ambiguous=True), sensor, m12, view, state)
        assert step.action == "retouch"
        state, sensor, touches = step.state, sensor @ step.touch_at, touches + 1
    for k in range(4):  # trusted first touches of each pair, 8° apart from their turned ones
        est = _estimate(0.0)
        est.T_sp_sh = sensor.inverse() @ SE2(0.2, -0.1, 30.0 + 8.0 * (k % 2))
        step = next_step(est, sensor, m12, view, state)
        if step.action != "reverse":
            break
        state, sensor, touches = step.state, sensor @ step.touch_at, touches + 1
    assert step.action == "refuse" and "second reversal pair" in step.note
    assert touches == max_hole_touches(m12.process)
