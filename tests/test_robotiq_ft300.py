"""The Robotiq FT 300 stream plugin against a pty simulator."""

from __future__ import annotations

import time

import pytest

from cell.errors import DeviceError, DeviceTimeoutError
from plugins.devices.robotiq_ft300 import START_STREAM, RobotiqFT300, StreamParser, encode_frame
from plugins.simulators.robotiq_ft300 import FT300Simulator


@pytest.fixture
def sim():
    s = FT300Simulator()
    yield s
    s.close()


def connected(sim) -> RobotiqFT300:
    ft = RobotiqFT300(sim.port)
    ft.connect()
    return ft


def poll_for(ft: RobotiqFT300, seconds: float) -> None:
    """Read the wrench as a control loop does, for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ft.wrench()
        time.sleep(0.005)


def test_start_command_is_the_manuals_frame():
    # Robotiq FT 300 manual, "data stream": write 0x0200 to register 410
    assert START_STREAM.hex(" ") == "09 10 01 9a 00 01 02 02 00 cd ca"


def test_parser_decodes_scaled_values_and_resyncs_after_garbage():
    frame = encode_frame(1.5, -2.0, 9.81, 0.1, -0.2, 0.05)
    parser = StreamParser()
    out = parser.feed(b"\xaa\x20" + frame[:9], 0.0) + parser.feed(
        frame[9:] + b"\x20\x4e\x01" + frame, 0.0
    )
    assert len(out) == 2
    w = out[0]
    assert (w.fx, w.fy, w.fz) == pytest.approx((1.5, -2.0, 9.81))
    assert (w.tx, w.ty, w.tz) == pytest.approx((100.0, -200.0, 50.0))  # N·mm
    assert parser.skipped_bytes > 0


def test_stream_delivers_the_wrench(sim):
    ft = connected(sim)
    w = ft.wrench()
    assert w.fz == pytest.approx(9.81) and w.tx == pytest.approx(100.0)
    ft.close()


@pytest.mark.parametrize("mode", ["garbage", "torn"])
def test_stream_survives_garbage_and_torn_frames(sim, mode):
    ft = connected(sim)
    sim.mode = mode
    for _ in range(5):
        assert ft.wrench().fz == pytest.approx(9.81)
    ft.close()


def test_stopped_stream_is_a_timeout(sim):
    ft = connected(sim)
    sim.mode = "silent"
    with pytest.raises(DeviceTimeoutError, match="stream stopped"):
        poll_for(ft, 1.0)  # the last frame stays valid for the 0.2 s stream timeout only


def test_corrupted_stream_is_bad_communication(sim):
    ft = connected(sim)
    sim.mode = "corrupt"
    with pytest.raises(DeviceError, match="bad communication"):
        poll_for(ft, 1.0)


def test_no_stream_without_the_start_command_times_out(sim):
    sim.mode = "silent"
    with pytest.raises(DeviceTimeoutError):
        connected(sim)


def test_unplugged_adapter_is_a_device_error(sim):
    ft = connected(sim)
    sim.unplug()
    with pytest.raises(DeviceError):
        for _ in range(5):
            ft.wrench()


def test_a_reconnect_after_bad_frames_starts_clean_and_streams_again(sim):
    ft = connected(sim)
    try:
        sim.mode = "corrupt"
        with pytest.raises(DeviceError, match="corrupted frames in a row"):
            poll_for(ft, 1.0)
        sim.mode = "ok"
        ft.connect()  # what the robot plugin does between cycles
        assert ft.parser.bad_frames == 0
        poll_for(ft, 0.2)
        assert ft.latest is not None and ft.parser.bad_frames == 0
    finally:
        ft.close()
