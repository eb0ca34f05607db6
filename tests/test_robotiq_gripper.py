"""The Robotiq 2F gripper plugin against a byte-exact simulator on a pty pair."""

from __future__ import annotations

import time

import pytest

from cell.errors import DeviceError, DeviceTimeoutError, GraspLostError
from plugins.devices.modbus_rtu import crc16, read_registers_request, write_registers_request
from plugins.devices.robotiq_gripper import RobotiqGripper, command_bytes
from plugins.simulators.robotiq_gripper import RobotiqSimulator
from tests.conftest import wait_until


@pytest.fixture
def sim():
    s = RobotiqSimulator()
    yield s
    s.close()


def gripper(sim, **kw):
    g = RobotiqGripper(sim.port, **kw)
    g.connect()
    return g


# Example frames of the Robotiq 2F-85/2F-140 instruction manual (Modbus RTU section).
def test_request_bytes_match_the_manuals_examples():
    assert (
        write_registers_request(9, 1000, command_bytes(False, False)).hex(" ")
        == "09 10 03 e8 00 03 06 00 00 00 00 00 00 73 30"
    )
    assert (
        write_registers_request(9, 1000, command_bytes(True, True, 255, 255, 255)).hex(" ")
        == "09 10 03 e8 00 03 06 09 00 00 ff ff ff 42 29"
    )
    assert read_registers_request(9, 2000, 1).hex(" ") == "09 03 07 d0 00 01 85 cf"
    assert crc16(bytes.fromhex("09 03 07 d0 00 01")) == bytes.fromhex("85 cf")


def test_activate_then_grasp_detects_the_object(sim):
    g = gripper(sim)
    assert g.activate(poll_s=0.0).activation_state == 3
    assert g.grasp() is True
    st = g.status()
    assert st.object_state == 2 and st.position == 120
    assert sim.requests[1] == write_registers_request(9, 1000, command_bytes(False, False))
    g.release()
    assert g.status().position == 0


def test_closing_on_nothing_reports_no_object():
    sim = RobotiqSimulator(object_at=None)
    try:
        g = gripper(sim)
        g.activate(poll_s=0.0)
        assert g.grasp() is False
    finally:
        sim.close()


def test_object_lost_while_holding_is_a_grasp_fault(sim):
    g = gripper(sim)
    g.activate(poll_s=0.0)
    assert g.grasp()
    sim.drop_object()
    with pytest.raises(GraspLostError, match="object lost"):
        g.check_holding()


def test_silent_device_times_out(sim):
    sim.mode = "silent"
    with pytest.raises(DeviceTimeoutError, match="did not answer"):
        gripper(sim)


def test_wrong_slave_id_gets_silence_not_an_answer(sim):
    with pytest.raises(DeviceTimeoutError, match="slave 7 did not answer"):
        gripper(sim, slave=7)


def test_corrupted_reply_is_rejected(sim):
    g = gripper(sim)
    sim.mode = "corrupt"
    with pytest.raises(DeviceError, match="bad CRC"):
        g.status()


def test_torn_reply_is_rejected(sim):
    g = gripper(sim)
    sim.mode = "torn"
    with pytest.raises(DeviceError, match="torn reply"):
        g.status()


def test_fault_code_is_decoded(sim):
    g = gripper(sim)
    sim.fault = 0x09
    with pytest.raises(DeviceError, match="no communication for at least 1 s"):
        g.status()


def test_unplugged_adapter_is_a_device_error(sim):
    g = gripper(sim)
    sim.unplug()
    with pytest.raises(DeviceError):
        g.status()


def test_silence_for_a_second_faults_and_the_keepalive_prevents_it(sim):
    quiet = RobotiqGripper(sim.port)
    quiet.connect()
    quiet.activate()
    time.sleep(1.1)  # the manual: gFLT 9 after 1 s without communication
    with pytest.raises(DeviceError, match="0x9: no communication"):
        quiet.status()
    quiet.activate()  # a new activation clears it
    quiet.start_keepalive(0.2)
    time.sleep(1.3)
    assert quiet.status().fault == 0 and quiet.keepalive_error is None
    quiet.close()


def test_time_the_simulator_itself_could_not_run_is_not_counted_as_silence(sim):
    g = gripper(sim)
    try:
        g.activate()
        g.start_keepalive(0.2)
        sim.hold_off_next_s = 1.5  # the process held off: requests queue unheard meanwhile
        wait_until(lambda: sim.held_off_s >= 1.4, "the simulator's hold-off accounted")
        assert g.status().fault == 0 and sim.fault == 0
    finally:
        g.close()


def test_one_bad_crc_is_retried_and_the_keepalive_never_stops(sim):
    g = gripper(sim)
    try:
        g.start_keepalive(0.05)
        sim.corrupt_next = 1
        assert g.status().fault == 0  # the damaged reply is read again
        assert g.retried_reads >= 1
        sim.mode = "corrupt"  # every poll fails: counted, the thread lives on
        wait_until(lambda: g.keepalive_failures >= 2, "two failed polls counted")
        assert g.keepalive_error
        sim.mode = "ok"
        wait_until(lambda: g.keepalive_error is None, "a poll answered again")
        assert g.keepalive_age_s() < 5.0
    finally:
        g.close()


def test_connect_reactivates_a_gripper_in_a_communication_fault(sim):
    g = gripper(sim)
    g.close()
    sim.fault = 0x09  # left without traffic for over a second
    g2 = RobotiqGripper(sim.port)
    try:
        g2.connect()  # clears it by re-activating, instead of raising on it
        assert g2.status().fault == 0 and g2.status().activation_state == 3
    finally:
        g2.close()


def test_clear_major_fault_reactivates_only_a_gripper_in_a_major_fault(sim):
    g = gripper(sim)
    try:
        writes = len(sim.requests)
        assert g.clear_major_fault() is None  # no fault: the fingers are left alone
        assert not any(r[1] == 0x10 for r in sim.requests[writes:])  # no command written
        sim.fault = 0x05  # a priority fault is not cleared by re-activation
        assert g.clear_major_fault() is None
        sim.fault = 0x09
        cleared = g.clear_major_fault()
        assert cleared is not None and cleared.fault == 0x09
        assert g.status().fault == 0 and g.status().activation_state == 3
    finally:
        g.close()
