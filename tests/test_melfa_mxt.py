"""MELFA real-time external control against a UDP simulator on 127.0.0.1."""

from __future__ import annotations

import struct
import time

import pytest

from cell.errors import DeviceError, DeviceTimeoutError
from plugins.devices.melfa_mxt import END, MOVE, NULL, POSE, SIZE, MelfaRealtime, MxtPacket
from plugins.simulators.melfa_mxt import MelfaSimulator


@pytest.fixture
def sim():
    s = MelfaSimulator()
    yield s
    s.close()


def test_packet_layout_is_the_drivers_196_bytes():
    # rt_exc_def.hpp (Mitsubishi's ROS 2 driver): u16 Command, SendType, RecvType, reserve;
    # 8 × f32 pose; u32 sflg1, sflg2; 6 × u16 I/O; u32 CCount; 3 monitor blocks
    assert SIZE == 196
    raw = MxtPacket(MOVE, POSE, POSE, (1.0,) * 8, ccount=7).encode()
    assert raw[:8] == bytes.fromhex("0100 0100 0100 0000")
    assert raw[8:12] == struct.pack("<f", 1.0) == bytes.fromhex("0000803f")
    assert raw[60:64] == bytes.fromhex("07000000")  # CCount, little-endian
    assert MxtPacket(NULL).encode() == bytes(4) + bytes.fromhex("0100") + bytes(SIZE - 6)


def test_round_trip_decodes_every_field():
    pkt = MxtPacket(
        MOVE, POSE, POSE, (1, 2, 3, 0.1, 0.2, 0.3, 0, 0), (5, 6), (1, 2, 3, 4, 5, 6), 99
    )
    back = MxtPacket.decode(pkt.encode())
    assert back.command == MOVE and back.ccount == 99 and back.flags == (5, 6)
    assert back.data[:3] == (1.0, 2.0, 3.0) and back.io == (1, 2, 3, 4, 5, 6)


def test_move_converges_in_mm_and_degrees(sim):
    # a loaded CI machine may not schedule the simulator within two 7.1 ms cycles
    robot = MelfaRealtime("127.0.0.1", sim.port, "CR750", recv_timeout_s=0.5)
    x, y, z, a, b, c = robot.connect()
    assert (x, z) == pytest.approx((300.0, 400.0)) and a == pytest.approx(180.0)
    for _ in range(30):
        pose = robot.move(310.0, 5.0, 395.0, 180.0, 0.0, 90.0)
    assert pose[:3] == pytest.approx((310.0, 5.0, 395.0)) and pose[5] == pytest.approx(90.0)
    robot.close()
    deadline = time.monotonic() + 2.0
    while sim.received[-1].command != END and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sim.received[-1].command == END
    assert [p.ccount for p in sim.received[:3]] == [1, 2, 3]


def test_controller_that_stops_answering_times_out_then_is_down(sim):
    robot = MelfaRealtime("127.0.0.1", sim.port, "CR750", max_lost=5, recv_timeout_s=0.05)
    robot.connect()
    sim.silent = True
    for _ in range(4):
        with pytest.raises(DeviceTimeoutError):
            robot.move(300, 0, 400, 180, 0, 180)
    with pytest.raises(DeviceError, match="robot down"):
        robot.move(300, 0, 400, 180, 0, 180)


def test_a_late_reply_is_skipped_by_its_ccount_and_never_shifts_the_replies():
    from plugins.devices.melfa_mxt import MelfaRealtime
    from plugins.simulators.melfa_mxt import MelfaSimulator

    sim = MelfaSimulator()
    arm = MelfaRealtime("127.0.0.1", sim.port, "CR800")
    try:
        arm.connect()
        sim.late_replies = 1
        with pytest.raises(DeviceTimeoutError):
            arm.move(301.0, 0.0, 400.0, 180.0, 0.0, 180.0)
        assert arm.move(302.0, 0.0, 400.0, 180.0, 0.0, 180.0)[0] == pytest.approx(302.0)
        time.sleep(0.05)  # the late reply to the first move is waiting in the socket now
        pose = arm.move(303.0, 0.0, 400.0, 180.0, 0.0, 180.0)
        assert pose[0] == pytest.approx(303.0)  # this move's reply, not the stale one
        assert arm.late_total == 1
    finally:
        arm.close()
        sim.close()
