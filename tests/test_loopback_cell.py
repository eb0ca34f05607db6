"""The real plugins end to end against the device simulators (the loopback cell), and what
happens when one simulator dies mid-cycle."""

from __future__ import annotations

import json
import time

import pytest
import yaml

from cell.runner import Runner
from tests.conftest import CONNECTORS, ROOT
from tests.helpers import recipe_copy, states_and_outcome, write_yaml

LOOPBACK = ROOT / "recipes" / "cells" / "melfa_rv4frl_loopback.yaml"


def loopback_cell(tmp_path, ft: str = "ft300"):
    """The shipped loopback config, with short frame timeouts and the chosen wrist F/T."""
    data = yaml.safe_load(LOOPBACK.read_text())
    data["sensor"]["params"]["frame_timeout_s"] = 3.0
    if ft == "ati_netcan":
        data["robot"]["params"]["ft_sensor"] = {
            "kind": "ati_netcan",
            "interface": "virtual",
            "channel": "loopback:ati_netcan",
        }
    return write_yaml(tmp_path / f"loopback_{ft}.yaml", data)


@pytest.mark.parametrize(
    "connector,ft", [("usb_c", "ft300"), ("lightning", "ati_netcan"), ("audio_jack", "ft300")]
)
def test_loopback_cycle_inserts_over_the_real_protocols(tmp_path, connector, ft):
    runner = Runner(
        CONNECTORS / f"{connector}.yaml", loopback_cell(tmp_path, ft), seed=3, log_dir=tmp_path
    )
    try:
        result = runner.run_cycle(0)
        lb = runner.environment
        assert result.outcome == "success", result.cause
        assert result.error["trans_mm"] < 0.4  # against the tactile feed's simulation truth
        moves = [p for p in lb.melfa.received if p.command == 1]
        assert len(moves) > 200  # one MXT MOVE per 3.5 ms controller cycle
        assert lb.feed.rendered >= 2  # the peg and the hole, rendered as the gel pressed them
        assert lb.world.last_contact is not None and lb.world.last_contact.outcome.success
    finally:
        runner.close()
    states, outcome = states_and_outcome(result.log)
    assert states[-1] == "done" and outcome["outcome"] == "success"


def kill_when(monkeypatch, runner, device: str, state: str) -> None:
    """Kill one simulator as the cycle enters ``state``."""
    import cell.sequence as seq

    original = seq.Cycle._log_transition

    def hook(self, event):
        original(self, event)
        if self.state == state and runner.environment.alive[device]:
            runner.environment.kill(device)

    monkeypatch.setattr(seq.Cycle, "_log_transition", hook)


@pytest.mark.parametrize(
    "device,ft,state,cause",
    [
        ("melfa", "ft300", "stiffness_insert", "robot down"),
        ("gripper", "ft300", "approach", "melfa gripper"),
        ("ft300", "ft300", "stiffness_insert", "FT 300 link lost"),
        ("ati_netcan", "ati_netcan", "stiffness_insert", "did not answer opcode"),
        ("tactile", "ft300", "approach", "no new frame within 3.0 s"),
    ],
)
def test_killed_simulator_ends_the_cycle_safe_and_the_next_reports_it_down(
    tmp_path, monkeypatch, device, ft, state, cause
):
    runner = Runner(
        CONNECTORS / "usb_c.yaml", loopback_cell(tmp_path, ft), seed=1, log_dir=tmp_path
    )
    try:
        kill_when(monkeypatch, runner, device, state)
        first = runner.run_cycle(0)
        t0 = time.monotonic()
        second = runner.run_cycle(1)
        second_s = time.monotonic() - t0
    finally:
        runner.close()
    failed_in = "touch" if device == "tactile" else state
    assert first.outcome == "failed" and first.failed_state == failed_in, first.cause
    assert cause in first.cause, first.cause
    states, outcome = states_and_outcome(first.log)
    assert states[-2:] == ["safe", "aborted"] and cause in outcome["cause"]
    assert second.outcome == "failed" and second.failed_state == "grasp_from_jig", second.cause
    assert "down" in second.cause, second.cause
    assert second_s < 10.0  # reported, not hung


def test_admittance_loop_holds_below_a_too_low_force_limit(tmp_path):
    # USB-C's detents need 10 N; a 12 N limit makes the admittance loop push at 0.8 × 12 N and
    # stall in the detents, or, where the detent force rises faster than the 100 Hz F/T
    # stream shows it, stop on the limit: either way it reports and stops, overshooting by
    # at most about one F/T sample of the detent's rise (100 N/mm × 0.0175 mm per cycle).
    recipe = recipe_copy(tmp_path, "usb_c", force_limit_n=12.0)
    runner = Runner(recipe, loopback_cell(tmp_path), seed=3, log_dir=tmp_path)
    try:
        result = runner.run_cycle(0)
        trace_max = max(w.fz for w in runner.last_record.insertion.trace)
    finally:
        runner.close()
    assert result.failed_state == "stiffness_insert", result.cause
    assert "jammed at" in result.cause or "force limit" in result.cause, result.cause
    assert trace_max <= 12.0 + 2.0


def test_doctor_reports_every_loopback_device():
    from tests.test_cli import cell

    proc = cell("doctor", "--cell", LOOPBACK, "--json")
    assert proc.returncode == 0, proc.stderr
    reports = {r["role"]: r for r in json.loads(proc.stdout)}
    robot = reports["robot"]["details"]
    assert "MELFA CR800 at 127.0.0.1" in robot["arm"] and "gFLT 0" in robot["gripper"]
    assert robot["wrench_rate_hz"] > 50  # the FT 300 streams at about 100 Hz: a number, in Hz
    assert isinstance(robot["connect_ms"], int)
    assert reports["sensor"]["ok"] and reports["estimator"]["ok"]


def test_doctor_names_each_device_that_does_not_answer(tmp_path):
    from tests.test_cli import cell

    data = yaml.safe_load(LOOPBACK.read_text())
    del data["loopback"]
    data["sensor"]["params"]["source"] = str(tmp_path / "no-camera")
    rp = data["robot"]["params"]
    rp["port"] = 9  # UDP discard port on 127.0.0.1: nobody answers
    rp["gripper"]["port"] = str(tmp_path / "ttyUSB0")
    rp["ft_sensor"]["port"] = str(tmp_path / "ttyUSB1")
    proc = cell("doctor", "--cell", write_yaml(tmp_path / "dead.yaml", data))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    text = " ".join(proc.stdout.split())
    assert text.count("DOWN") >= 2
    for fragment in ("no such camera", "no answer to 10 NULL packets", "ttyUSB0", "ttyUSB1"):
        assert fragment in text, text
    assert text.count("no answer to 10 NULL packets") == 1, text  # said once, not three times
    assert "WARN" not in proc.stdout + proc.stderr  # no OpenCV log line leaks into the report


def _fault_gripper_after_the_peg_touch(runner, code: int) -> None:
    """Raise gFLT ``code`` on the gripper simulator once the peg touch is captured, after the
    cycle's health check and before the grasp (as a second without traffic would)."""
    capture = runner.sensor.capture

    def capture_then_fault(kind):
        frame = capture(kind)
        if kind == "peg":
            runner.environment.gripper.fault = code
        return frame

    runner.sensor.capture = capture_then_fault


def test_a_gripper_fault_after_the_health_check_is_cleared_at_the_safe_height(tmp_path):
    from cell.logs.read import read_log

    runner = Runner(CONNECTORS / "usb_c.yaml", loopback_cell(tmp_path), seed=2, log_dir=tmp_path)
    try:
        _fault_gripper_after_the_peg_touch(runner, 0x09)
        result = runner.run_cycle(0)
        fault_after = runner.environment.gripper.fault
    finally:
        runner.close()
    assert result.outcome == "success", result.cause
    assert fault_after == 0
    messages = [m.data for m in read_log(result.log).topic("/cell/log")]
    assert any(b"fault 0x9" in m and b"cleared by re-activation" in m for m in messages)


def test_a_gripper_fault_re_activation_does_not_clear_fails_the_grasp_naming_it(tmp_path):
    runner = Runner(CONNECTORS / "usb_c.yaml", loopback_cell(tmp_path), seed=2, log_dir=tmp_path)
    try:
        _fault_gripper_after_the_peg_touch(runner, 0x0C)  # internal fault: the sim keeps it
        result = runner.run_cycle(0)
        grasped = runner.robot._holding
    finally:
        runner.close()
    assert result.outcome == "failed" and result.failed_state == "grasp_from_jig", result.cause
    assert "gripper fault 0xc" in result.cause, result.cause
    assert not grasped


def _insert_with_ft_drift(tmp_path, fz_offset_n: float):
    from cell.logs.read import read_log

    runner = Runner(CONNECTORS / "usb_c.yaml", loopback_cell(tmp_path), seed=4, log_dir=tmp_path)
    try:
        runner.environment.ft300.offset = (0.0, 0.0, fz_offset_n, 0.0, 0.0, 0.0)
        result = runner.run_cycle(0)
        limit = runner.recipe.process.force_limit_n
    finally:
        runner.close()
    wrench = [m.json() for m in read_log(result.log).topic("/robot/wrench")]
    return result, wrench, limit


def test_a_drifted_wrist_sensor_is_tared_in_free_air_before_the_insertion(tmp_path):
    result, wrench, _ = _insert_with_ft_drift(tmp_path, 4.0)
    assert result.outcome == "success", result.cause
    assert wrench and abs(wrench[0]["fz"]) < 0.5  # the 4 N drift is gone from what is judged


def test_a_free_air_force_beyond_half_the_limit_refuses_the_insertion(tmp_path):
    result, wrench, limit = _insert_with_ft_drift(tmp_path, -15.0)
    assert -15.0 < -0.5 * limit  # the drift this test injects is beyond the tare's bound
    assert result.outcome == "failed" and result.failed_state == "stiffness_insert"
    assert "Fz -15.0 N with the peg in free air" in result.cause, result.cause
    assert "needs zeroing" in result.cause and not wrench  # nothing was pushed


def test_the_tare_averages_distinct_frames_of_a_streaming_sensor():
    """A streaming F/T returns its newest frame: back-to-back reads repeat it, and the tare
    waits for as many distinct frames as it averages; one that stops sending leaves what
    arrived within the window."""
    from cell.contracts import Wrench
    from plugins.robot.melfa_cell import distinct_reads

    calls = iter(range(1000))

    def streaming() -> Wrench:  # a new frame every third read
        frame = next(calls) // 3
        return Wrench(float(frame), 0.0, 0.0, float(frame))

    frames = distinct_reads(streaming, 10, window_s=5.0, poll_s=0.0)
    assert [w.fz for w in frames] == [float(i) for i in range(10)]
    stuck = distinct_reads(lambda: Wrench(7.0, 0.0, 0.0, 1.5), 10, window_s=0.05, poll_s=0.0)
    assert [w.fz for w in stuck] == [1.5]
