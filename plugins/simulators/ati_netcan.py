"""An ATI Net CAN OEM transducer on a python-can bus (``virtual`` in tests and loopback).

Answers the opcodes of :mod:`plugins.devices.ati_netcan` frame for frame, with a fixed,
cross-coupled calibration matrix. ``wrench_source`` (N, N·mm) says what it feels. Failure
modes: ``silent`` (no replies) and ``status`` (a status word with an error bit set).
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable

import can
import numpy as np

from plugins.devices.ati_netcan import (
    READ_COUNTS,
    READ_FIRMWARE,
    READ_MATRIX,
    READ_SG,
    READ_UNITS,
    can_id,
)

COUNTS_PER_FORCE, COUNTS_PER_TORQUE = 1_000_000, 1_000_000


def _calibration_matrix() -> np.ndarray:
    """A fixed, well-conditioned gauge-to-wrench matrix with cross-talk (N or N·m per count)."""
    rng = np.random.default_rng(9610)
    return np.diag([8000.0, 8000.0, 16000.0, 200.0, 200.0, 200.0]) @ (
        np.eye(6) + 0.05 * rng.standard_normal((6, 6))
    )


class AtiNetCanSimulator:
    def __init__(
        self,
        channel: str,
        base: int = 0,
        interface: str = "virtual",
        wrench_source: Callable[[], tuple[float, ...]] | None = None,
    ):
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self.base = base
        self.matrix = _calibration_matrix()
        self.bias_counts = np.array([120, -80, 40, 15, -25, 5], dtype=np.float64)
        self.wrench_source = wrench_source or (lambda: (1.0, -2.0, 9.81, 10.0, -20.0, 5.0))
        self.mode = "ok"
        self.status_word = 0x0400  # the bit set in ``status`` mode
        self.requests: list[can.Message] = []
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def gauges(self) -> np.ndarray:
        """The int16 gauge counts that make the transducer report the current wrench."""
        fx, fy, fz, tx, ty, tz = self.wrench_source()
        ft = np.array([fx, fy, fz, tx / 1000.0, ty / 1000.0, tz / 1000.0])  # N, N·m
        counts = ft * np.array([COUNTS_PER_FORCE] * 3 + [COUNTS_PER_TORQUE] * 3)
        sg = np.linalg.solve(self.matrix, counts) + self.bias_counts
        return np.clip(np.round(sg), -32768, 32767).astype(int)

    def _send(self, opcode: int, data: bytes) -> None:
        self.bus.send(
            can.Message(arbitration_id=can_id(self.base, opcode), data=data, is_extended_id=False)
        )

    def _answer(self, opcode: int, data: bytes) -> None:
        if opcode == READ_SG:
            sg = self.gauges()
            status = self.status_word if self.mode == "status" else 0
            self._send(READ_SG, struct.pack(">Hhhh", status, sg[0], sg[2], sg[4]))
            self._send(READ_SG + 1, struct.pack(">hhh", sg[1], sg[3], sg[5]))
        elif opcode == READ_MATRIX and data and data[0] < 6:
            row = self.matrix[data[0]]
            for i in range(3):
                self._send(READ_MATRIX + i, struct.pack(">ff", row[2 * i], row[2 * i + 1]))
        elif opcode == READ_COUNTS:
            self._send(READ_COUNTS, struct.pack(">II", COUNTS_PER_FORCE, COUNTS_PER_TORQUE))
        elif opcode == READ_UNITS:
            self._send(READ_UNITS, bytes([2, 3]))  # N, N·m
        elif opcode == READ_FIRMWARE:
            self._send(READ_FIRMWARE, struct.pack(">BBH", 1, 3, 17))

    def _serve(self) -> None:
        while not self._stop:
            msg = self.bus.recv(0.05)
            if msg is None or msg.arbitration_id >> 4 != self.base:
                continue
            self.requests.append(msg)
            if self.mode != "silent":
                self._answer(msg.arbitration_id & 0xF, bytes(msg.data))

    def close(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        self.bus.shutdown()
