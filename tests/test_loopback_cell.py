"""The real plugins end to end against the device simulators (the loopback cell), and what
happens when one simulator dies mid-cycle."""

from __future__ import annotations

import time

import pytest
import yaml

from cell.runner import Runner
from tests.conftest import CONNECTORS, ROOT
from tests.helpers import states_and_outcome, write_yaml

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
        lb = runner.loopback
        assert result.outcome == "success", result.cause
        assert result.error["trans_mm"] < 0.4  # against the tactile feed's simulation truth
        moves = [p for p in lb.melfa.received if p.command == 1]
        assert len(moves) > 200  # one MXT MOVE per 3.5 ms controller cycle
        assert lb.feed.rendered >= 2  # the peg and the hole, rendered as the gel pressed them
        assert lb.world.contact is not None and lb.world.contact.outcome.success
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
        if self.state == state and runner.loopback.alive[device]:
            runner.loopback.kill(device)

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
