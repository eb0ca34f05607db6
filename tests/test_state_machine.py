"""The cycle's state machine: every fault path ends in the safe state with a readable log."""

from __future__ import annotations

import numpy as np
import pytest

from cell.contracts import Estimate
from cell.geometry import SE2
from cell.logs.read import read_log
from cell.runner import Runner
from cell.sequence import STATES, mermaid_diagram
from cell.touch_policy import (
    FIT_MARGIN_MM,
    TouchState,
    next_step,
    retouch_centre_mm,
    retouch_pose,
    retouch_reason,
    turn_to_fit_view,
    view_clearance_mm,
)
from tests.conftest import CONNECTORS, MINI_HALF_VIEW_MM, SIM_CELL
from tests.helpers import cell_copy, recipe_copy, states_and_outcome


def assert_safe_ending(result, failed_state, cause_fragment):
    assert result.outcome == "failed"
    assert result.failed_state == failed_state, result.cause
    assert cause_fragment in result.cause, result.cause
    states, outcome = states_and_outcome(result.log)
    assert states[-2:] == ["safe", "aborted"]
    assert outcome["outcome"] == "failed" and outcome["failed_state"] == failed_state


def _fault_after(runner, role, message, when_state):
    """Inject a device fault once the cycle reaches ``when_state`` (through the logger hook)."""
    import cell.sequence as seq

    original = seq.Cycle._log_transition

    def hook(self, event):
        original(self, event)
        if self.state == when_state:
            runner.world.faults[role] = message

    return original, hook


@pytest.mark.parametrize(
    "role,state,fragment",
    [
        ("sensor", "touch", "taxim_sim: camera unplugged"),
        ("robot", "approach", "sim robot: controller not answering"),
        ("robot", "stiffness_insert", "sim robot: controller not answering"),
    ],
)
def test_device_fault_in_any_state_ends_safe(tmp_path, monkeypatch, role, state, fragment):
    import cell.sequence as seq

    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    message = fragment.split(": ", 1)[1]
    original, hook = _fault_after(runner, role, message, state)
    monkeypatch.setattr(seq.Cycle, "_log_transition", hook)
    result = runner.run_cycle(0)
    assert_safe_ending(result, state, fragment)


def test_grasp_lost_during_move_ends_safe(tmp_path, monkeypatch):
    import cell.sequence as seq

    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    _, hook = _fault_after(runner, "grasp", "fingers slipped", "approach")
    monkeypatch.setattr(seq.Cycle, "_log_transition", hook)
    assert_safe_ending(runner.run_cycle(0), "approach", "object lost during move")


def test_low_confidence_retouches_then_aborts(tmp_path):
    recipe = recipe_copy(tmp_path, min_confidence=0.99, retouch_retries=2)
    runner = Runner(recipe, SIM_CELL, seed=0, log_dir=tmp_path)
    result = runner.run_cycle(0)
    assert_safe_ending(result, "estimate", "below recipe minimum 0.99 after 2 re-touches")
    assert result.retouches == 2
    states, _ = states_and_outcome(result.log)
    assert states.count("touch") == 3


def _rectangle_mm(width: float, height: float) -> np.ndarray:
    """The corners and edge midpoints of a ``width`` x ``height`` mm rectangle, centred."""
    x, y = width / 2, height / 2
    return np.array([[-x, -y], [0, -y], [x, -y], [x, 0], [x, y], [0, y], [-x, y], [-x, 0]])


def test_retouch_reason_doubts_low_confidence_and_ambiguity_and_re_centres_a_cut_opening(
    recipes,
):
    proc = recipes["usb_c"].process
    usb_c = _rectangle_mm(8.34, 2.56)

    def est(confidence=0.9, ambiguous=False, cut=False, peg=usb_c):
        return Estimate(
            SE2(4.0, -3.0, 30.0), confidence, confidence, 0.5, ambiguous, "t", 0.0,
            peg_points_mm=peg, opening_cut_by_view=cut,
        )  # fmt: skip

    assert retouch_reason(est(), proc, MINI_HALF_VIEW_MM) == ("", True)
    why, may_insert = retouch_reason(est(confidence=0.1, cut=True), proc, MINI_HALF_VIEW_MM)
    assert "below recipe minimum" in why and not may_insert
    why, may_insert = retouch_reason(est(ambiguous=True), proc, MINI_HALF_VIEW_MM)
    assert "ambiguous" in why and not may_insert
    # an opening a view centred on it would hold whole: seen cut, it is never inserted on
    why, may_insert = retouch_reason(est(cut=True), proc, MINI_HALF_VIEW_MM)
    assert "cut by the edge of the view, though a view centred on it holds it" in why
    assert not may_insert
    np.testing.assert_allclose(retouch_centre_mm(est(cut=True), proc), [4.0, -3.0])
    # one no view holds with 1 mm to spare (17.5 x 12.5 mm in the 18.8 x 14.1 mm view; any
    # turn): cut it stays, and it is inserted on once the re-touches are spent
    for peg in (_rectangle_mm(17.5, 12.5), _rectangle_mm(12.5, 17.5), _rectangle_mm(25.0, 4)):
        why, may_insert = retouch_reason(est(cut=True, peg=peg), proc, MINI_HALF_VIEW_MM)
        assert "cut by the edge of the view, which cannot hold it whole" in why and may_insert
    # a 16 mm long opening fits once the re-touch lays it along the view's long side
    assert not retouch_reason(est(cut=True, peg=_rectangle_mm(4, 16)), proc, MINI_HALF_VIEW_MM)[1]


def test_a_cut_opening_still_cut_when_the_re_touches_are_spent_is_refused_unless_no_view_holds_it(
    recipes,
):
    recipe = recipes["rj45"]
    spent = TouchState(retouches=recipe.process.retouch_retries)

    def cut(peg):
        return Estimate(
            SE2(-4.0, -4.0, 0.0), 0.95, 0.95, 0.5, False, "t", 0.0,
            peg_points_mm=peg, opening_cut_by_view=True,
        )  # fmt: skip

    rj45 = cut(_rectangle_mm(11.9, 8.4))  # fits the view with 1.38 mm to spare
    step = next_step(rj45, SE2(), recipe, MINI_HALF_VIEW_MM, TouchState())
    assert step.action == "retouch" and step.state.retouches == 1
    np.testing.assert_allclose([step.touch_at.x_mm, step.touch_at.y_mm], [-4.0, -4.0])
    step = next_step(rj45, SE2(), recipe, MINI_HALF_VIEW_MM, spent)
    assert step.action == "refuse" and "though a view centred on it holds it" in step.note
    wide = cut(_rectangle_mm(25.0, 4.0))
    step = next_step(wide, SE2(), recipe, MINI_HALF_VIEW_MM, spent)
    assert step.action == "insert" and step.estimate is wide
    assert "which cannot hold it whole" in step.note


def test_an_ambiguous_turn_is_named_and_re_touched_where_it_would_be_decided(recipes):
    proc = recipes["usb_b"].process
    at = np.array([2.5, -3.0])
    est = Estimate(
        SE2(1.0, 0.5, 30.0), 0.97, 0.97, 0.004, True, "t", 0.0,
        peg_points_mm=np.zeros((5, 2)), rival_turn_deg=-178.6, retouch_at_mm=at,
    )  # fmt: skip
    why, may_insert = retouch_reason(est, proc, MINI_HALF_VIEW_MM)
    assert not may_insert
    assert "turned 179°, which the part's symmetry does not allow" in why
    np.testing.assert_allclose(retouch_centre_mm(est, proc), at)
    undecidable = Estimate(
        SE2(1.0, 0.5, 30.0), 0.97, 0.97, 0.004, True, "t", 0.0,
        peg_points_mm=np.zeros((5, 2)), hole_points_mm=np.ones((5, 2)), rival_turn_deg=90.0,
    )  # fmt: skip
    np.testing.assert_allclose(retouch_centre_mm(undecidable, proc), [1.0, 1.0])


def test_an_opening_cut_by_the_view_is_re_touched_centred_and_then_inserted(tmp_path):
    # seed 0, cycle 9 of the demo: the first touch sees the receptacle run off the view
    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    result = runner.run_cycle(9)
    assert result.outcome == "success" and result.retouches == 1
    estimates = [m.json() for m in read_log(result.log).topic("/cell/estimate")]
    assert [e["opening_cut_by_view"] for e in estimates] == [True, False]
    second = estimates[1]["T_sp_sh"]  # the re-touch was centred on the first estimate
    assert np.hypot(second["x_mm"], second["y_mm"]) < 1.0
    assert result.error["trans_mm"] < 0.1


def test_the_background_is_handed_to_the_estimator_when_captured_before_the_touches(
    tmp_path, monkeypatch
):
    runner = Runner(CONNECTORS / "audio_jack.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    est, sensor, calls = runner.estimator, runner.sensor, []

    def spy(obj, name, label):
        original = getattr(obj, name)

        def call(*args):
            calls.append((label(*args), args[-1]))
            return original(*args)

        monkeypatch.setattr(obj, name, call)

    spy(est, "prepare", lambda bg: "prepare")
    spy(est, "estimate", lambda peg, hole, bg: "estimate")
    spy(sensor, "capture", lambda kind: f"capture {kind}")
    result = runner.run_cycle(0)
    assert result.outcome == "success", result.cause
    assert [c[0] for c in calls] == ["prepare", "capture peg", "capture hole", "estimate"]
    assert calls[0][1] is calls[-1][1]  # the very background frame the estimate is given


def test_emergency_stop_requested_before_a_state_ends_safe_there(tmp_path, monkeypatch):
    import cell.sequence as seq

    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    original = seq.Cycle._log_transition

    def hook(self, event):
        original(self, event)
        if self.state == "estimate":
            runner.estop.request("test", "operator e-stop")

    monkeypatch.setattr(seq.Cycle, "_log_transition", hook)
    result = runner.run_cycle(0)
    assert_safe_ending(result, "estimate", "operator e-stop (test)")
    assert runner.last_record.failure_kind == "emergency_stop"
    assert list(runner.run(3)) == []  # no cycle starts once a stop was requested


def test_state_timeout_ends_safe(tmp_path):
    cell = cell_copy(tmp_path, state_timeout_s=0.001)
    runner = Runner(CONNECTORS / "usb_c.yaml", cell, seed=0, log_dir=tmp_path)
    assert_safe_ending(runner.run_cycle(0), "grasp_from_jig", "timeout")


def test_force_limit_breach_ends_safe(tmp_path):
    # a stiff controller and a sloppy robot: the chamfer must push hard to centre the peg
    recipe = recipe_copy(tmp_path, lateral_stiffness_n_per_mm=200.0)
    cell = cell_copy(
        tmp_path, {"repeatability_mm": 0.15}, estimator={"plugin": "oracle", "params": {}}
    )
    runner = Runner(recipe, cell, seed=1, log_dir=tmp_path)
    result = runner.run_cycle(0)
    assert_safe_ending(result, "stiffness_insert", "limit 20")


def test_oracle_cycles_succeed_and_are_labelled(tmp_path):
    cell = cell_copy(tmp_path, estimator={"plugin": "oracle", "params": {}})
    runner = Runner(CONNECTORS / "lightning.yaml", cell, seed=5, log_dir=tmp_path)
    result = runner.run_cycle(0)
    assert result.outcome == "success" and result.oracle
    assert result.error["trans_mm"] < 1e-6


def test_same_seed_same_cycle_other_seed_other_cycle(tmp_path):
    a = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=7, log_dir=tmp_path).run_cycle(0)
    b = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=7, log_dir=tmp_path).run_cycle(0)
    c = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=8, log_dir=tmp_path).run_cycle(0)
    assert a.truth == b.truth and a.estimate == b.estimate and a.outcome == b.outcome
    assert a.truth != c.truth


def test_diagram_lists_every_state():
    text = mermaid_diagram()
    assert text.startswith("stateDiagram-v2")
    for state in STATES:
        assert state in text


def test_a_second_estop_during_the_safe_retract_forces_the_stop(tmp_path):
    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=0, log_dir=tmp_path)
    world = runner.world

    def observer(cycle, state):
        if state == "touch":  # while the gel is pressed on the hole (z = 0)
            world.alarms.append((world.clock_s + 0.6, lambda: runner.estop.request("test", "one")))
        elif state == "safe":  # while it retracts 50 mm at 250 mm/s: the operator presses again
            world.alarms.append((world.clock_s + 0.05, lambda: runner.estop.request("test", "two")))

    runner.observers.append(observer)
    result = runner.run_cycle(0)
    assert_safe_ending(result, "touch", "one (test)")
    log = read_log(result.log)
    safe = log.topic("/cell/safe")[-1].json()
    assert safe["forced"] and safe["kind"] == "emergency_stop"
    assert safe["stop_latency_sim_ms"] <= safe["control_period_ms"] + 1e-9
    assert 0 < runner.world.z_ee_mm < 0.5 * runner.cell.frames.safe_height_mm  # held mid-way
    messages = [m.data for m in log.topic("/cell/log")]
    assert any(b"retract interrupted, stop forced" in m for m in messages)


MINI_HALF_VIEW = (9.4, 7.05)  # mm: a 320 × 240 view at 0.059 mm per pixel


def _bar(length_mm: float, width_mm: float, axis_deg: float) -> np.ndarray:
    """Points filling a bar centred on the origin, its length along ``axis_deg``."""
    u, v = np.meshgrid(np.linspace(-length_mm / 2, length_mm / 2, 40),
                       np.linspace(-width_mm / 2, width_mm / 2, 8))  # fmt: skip
    return SE2(0.0, 0.0, axis_deg).apply(np.column_stack([u.ravel(), v.ravel()]))


def test_a_long_opening_across_the_short_side_of_the_view_is_re_touched_turned_along_it():
    bar = _bar(14.5, 8.0, 90.0)  # a long opening turned 90°: longer than the short side
    assert view_clearance_mm(bar, 0.0, MINI_HALF_VIEW) < 0
    turn = turn_to_fit_view(bar, MINI_HALF_VIEW)
    assert abs(abs(turn) - 90.0) < 1e-6
    assert view_clearance_mm(bar, turn, MINI_HALF_VIEW) >= FIT_MARGIN_MM
    slanted = _bar(16.0, 4.0, 35.0)
    turn = turn_to_fit_view(slanted, MINI_HALF_VIEW)
    assert abs(turn - 35.0) < 1e-6  # the bar laid along the view's long side (x)


def test_an_opening_that_fits_the_view_is_re_touched_unturned():
    assert turn_to_fit_view(_bar(9.0, 4.0, 90.0), MINI_HALF_VIEW) == 0.0
    assert turn_to_fit_view(np.zeros((1, 2)), MINI_HALF_VIEW) == 0.0


def test_the_re_touch_pose_centres_on_the_estimated_hole_and_turns_a_cut_long_opening(recipes):
    proc = recipes["rj45"].process
    peg = _bar(13.5, 8.0, 0.0)  # the peg's cross-section in the peg-touch frame
    est = Estimate(
        SE2(2.0, -4.0, 90.0), 0.97, 0.97, 0.3, False, "t", 0.0, peg_points_mm=peg,
        hole_points_mm=np.ones((5, 2)), opening_cut_by_view=True,
    )  # fmt: skip
    pose = retouch_pose(est, proc, MINI_HALF_VIEW)
    np.testing.assert_allclose([pose.x_mm, pose.y_mm], est.hole_centre_mm(), atol=1e-9)
    assert abs(abs(pose.theta_deg) - 90.0) < 1e-6
    seen = pose.inverse().apply(est.T_sp_sh.apply(peg))  # the footprint in the next view
    assert np.abs(seen[:, 0]).max() < MINI_HALF_VIEW[0] - FIT_MARGIN_MM
    assert np.abs(seen[:, 1]).max() < MINI_HALF_VIEW[1] - FIT_MARGIN_MM


def test_a_cut_rj45_opening_is_re_touched_with_the_sensor_turned_and_then_seen_whole(tmp_path):
    # development seed 11, cycle 26: the first touch cuts the jack's opening at the view's edge
    runner = Runner(CONNECTORS / "rj45.yaml", SIM_CELL, seed=11, log_dir=tmp_path)
    result = runner.run_cycle(26)
    assert result.outcome == "success" and result.retouches == 1
    log = read_log(result.log)
    estimates = [m.json() for m in log.topic("/cell/estimate")]
    assert [e["opening_cut_by_view"] for e in estimates] == [True, False]
    turns = [m.json()["T_w_sh"]["theta_deg"] for m in log.topic("/cell/frames")]
    assert abs((turns[1] - turns[0] + 180.0) % 360.0 - 180.0) > 20.0  # the sensor turned
    assert result.error["trans_mm"] < 0.2
