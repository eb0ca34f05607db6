"""A Robotiq FT 300 on a pty pair: streams 16-byte frames at 100 Hz once told to.

Modes: ``garbage`` (junk between frames), ``torn`` (every other frame cut short),
``corrupt`` (bad CRCs), ``silent`` (stream stops); the jam sequence stops the stream.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Callable

from plugins.devices.modbus_rtu import crc16
from plugins.devices.robotiq_ft300 import JAM, START_STREAM, encode_frame
from plugins.simulators.pty_device import PtyDevice


class FT300Simulator(PtyDevice):
    def __init__(
        self,
        rate_hz: float = 100.0,
        wrench_source: Callable[[], tuple[float, ...]] | None = None,
    ):
        super().__init__()
        self.wrench = (1.5, -2.0, 9.81, 0.1, -0.2, 0.05)  # N and N·m
        self.wrench_source = wrench_source  # loopback: (N, N·mm) from the shared world
        self.mode = "ok"
        #: added to every frame (N, N·m): a sensor's zero drift, as a test injects it
        self.offset = (0.0,) * 6
        self.streaming = False
        self.received = b""
        self.period = 1.0 / rate_hz
        self._n = 0
        self.start()

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop:
            try:
                ready, _, _ = select.select([self.master], [], [], 0.002)
                if ready:
                    self.received += os.read(self.master, 256)
                    # in arrival order: a jam then a new start (a reconnect) streams again
                    start, jam = self.received.rfind(START_STREAM), self.received.rfind(JAM[:10])
                    if start >= 0 and start > jam:
                        self.streaming = True
                        echo = START_STREAM[:6]
                        os.write(self.master, echo + crc16(echo))  # the write is acknowledged
                        self.received = b""
                    elif jam >= 0:
                        self.streaming = False
                        self.received = b""
                if self.streaming and time.monotonic() >= next_t and self.mode != "silent":
                    next_t = time.monotonic() + self.period
                    self._n += 1
                    wrench = self.wrench
                    if self.wrench_source is not None:
                        fx, fy, fz, tx, ty, tz = self.wrench_source()
                        wrench = (fx, fy, fz, tx / 1000.0, ty / 1000.0, tz / 1000.0)
                    wrench = tuple(v + o for v, o in zip(wrench, self.offset, strict=True))
                    # the sensor saturates at its int16 range (±327 N, ±32 N·m)
                    lim = (327.0, 327.0, 327.0, 32.7, 32.7, 32.7)
                    frame = encode_frame(
                        *(max(-m, min(m, v)) for v, m in zip(wrench, lim, strict=True))
                    )
                    if self.mode == "garbage":
                        frame = b"\x00\x13\x37\x20" + frame
                    elif self.mode == "torn" and self._n % 2:
                        frame = frame[:7]
                    elif self.mode == "corrupt":
                        frame = frame[:-1] + bytes([frame[-1] ^ 0x55])
                    os.write(self.master, frame)
            except OSError:
                return
