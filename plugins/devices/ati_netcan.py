"""ATI Net CAN OEM force/torque transducer over CAN, through python-can.

Protocol (ATI manual 9610-05-1030, summarised in ``shared/reference/facts.md``): every
request and reply uses the standard id ``(base << 4) | opcode``; payloads are big-endian.

- opcode 0x0 *read SG data*: empty request; two replies, opcode 0x0 (u16 status word, SG0,
  SG2, SG4) and opcode 0x1 (SG1, SG3, SG5), gauges as int16 counts;
- opcode 0x2 *read matrix row*: request ``[axis]``; three replies, opcodes 0x2–0x4, each two
  float32 coefficients (SG0…SG5 of that axis's row);
- opcode 0x7 *read counts*: u32 counts per force unit, u32 counts per torque unit;
- opcode 0x8 *read unit codes*: u8 force unit, u8 torque unit;
- opcode 0xF *read firmware version*: u8 major, u8 minor, u16 build.

Wrench = C · (sg − bias) / counts. Any nonzero status bit stops operation (raised as
:class:`cell.errors.DeviceError`). Forces are returned in N and torques in N·mm.
"""

from __future__ import annotations

import struct
import time

import can
import numpy as np

from cell.contracts import Wrench
from cell.errors import DeviceError, DeviceTimeoutError

READ_SG, READ_MATRIX, READ_COUNTS, READ_UNITS, READ_FIRMWARE = 0x0, 0x2, 0x7, 0x8, 0xF
#: Unit codes → factor to N (force) and to N·mm (torque).
FORCE_UNITS = {1: ("lbf", 4.448222), 2: ("N", 1.0), 4: ("kN", 1000.0), 5: ("kgf", 9.80665)}
TORQUE_UNITS = {1: ("lbf·in", 112.98483), 3: ("N·m", 1000.0), 4: ("N·mm", 1.0)}


def can_id(base: int, opcode: int) -> int:
    """The 11-bit id of an opcode for a transducer at ``base`` (0–0x7F)."""
    if not 0 <= base <= 0x7F or not 0 <= opcode <= 0xF:
        raise ValueError(f"base {base:#x} or opcode {opcode:#x} out of range")
    return (base << 4) | opcode


def status_text(status: int) -> str:
    """The status word as set bit numbers (manual: any set bit is an error)."""
    bits = [str(b) for b in range(16) if status >> b & 1]
    return f"status {status:#06x} (error bits {', '.join(bits)})"


class AtiNetCan:
    """Reads calibration at connect, tares, then polls strain gauges on request."""

    def __init__(
        self,
        channel: str,
        interface: str = "socketcan",
        base: int = 0,
        bitrate: int | None = None,
        timeout_s: float = 0.05,
        bias_samples: int = 8,
    ):
        self.channel, self.interface, self.base = channel, interface, base
        self.bitrate, self.timeout_s, self.bias_samples = bitrate, timeout_s, bias_samples
        self.bus: can.BusABC | None = None
        self.matrix = np.eye(6)
        self.counts = (1.0, 1.0)
        self.units = (2, 3)
        self.firmware = "?"
        self.bias = np.zeros(6)

    # ----------------------------------------------------------------- lifecycle
    def connect(self) -> None:
        kwargs = {"bitrate": self.bitrate} if self.bitrate else {}
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            raise DeviceError(f"CAN {self.interface}:{self.channel}: cannot open ({exc})") from exc
        major, minor, build = struct.unpack(">BBH", self._request(READ_FIRMWARE, b"", 1)[0][:4])
        self.firmware = f"{major}.{minor}.{build}"
        cpf, cpt = struct.unpack(">II", self._request(READ_COUNTS, b"", 1)[0][:8])
        if cpf == 0 or cpt == 0:
            raise DeviceError(f"ATI Net CAN: zero counts per unit ({cpf}, {cpt})")
        self.counts = (float(cpf), float(cpt))
        fu, tu = self._request(READ_UNITS, b"", 1)[0][:2]
        if fu not in FORCE_UNITS or tu not in TORQUE_UNITS:
            raise DeviceError(f"ATI Net CAN: unsupported unit codes force {fu}, torque {tu}")
        self.units = (fu, tu)
        rows = []
        for axis in range(6):
            parts = self._request(READ_MATRIX, bytes([axis]), 3)
            rows.append([v for p in parts for v in struct.unpack(">ff", p[:8])])
        self.matrix = np.asarray(rows, dtype=np.float64)
        self.bias = np.mean([self.read_gauges() for _ in range(self.bias_samples)], axis=0)

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    # ----------------------------------------------------------------- requests
    def _request(self, opcode: int, data: bytes, replies: int) -> list[bytes]:
        """Send one request; the payloads of its ``replies`` reply frames, in opcode order."""
        if self.bus is None:
            raise DeviceError(f"CAN {self.channel}: ATI Net CAN is not connected")
        try:
            msg_id = can_id(self.base, opcode)
            self.bus.send(can.Message(arbitration_id=msg_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise DeviceError(f"CAN {self.channel}: send failed ({exc})") from exc
        wanted = [can_id(self.base, opcode + i) for i in range(replies)]
        got: dict[int, bytes] = {}
        deadline = time.monotonic() + self.timeout_s
        while len(got) < replies:
            left = deadline - time.monotonic()
            msg = self.bus.recv(max(left, 0.0)) if left > 0 else None
            if msg is None:
                raise DeviceTimeoutError(
                    f"CAN {self.channel}: ATI Net CAN (base {self.base:#x}) did not answer "
                    f"opcode {opcode:#x} within {self.timeout_s * 1000:.0f} ms "
                    f"({len(got)} of {replies} frames)"
                )
            if msg.arbitration_id in wanted:
                got[msg.arbitration_id] = bytes(msg.data)
        return [got[i] for i in wanted]

    def read_gauges(self) -> np.ndarray:
        """Raw strain gauges SG0…SG5 (counts); raises on a nonzero status word."""
        first, second = self._request(READ_SG, b"", 2)
        if len(first) != 8 or len(second) != 6:
            raise DeviceError(
                f"CAN {self.channel}: SG frames of {len(first)} and {len(second)} bytes "
                "(expected 8 and 6)"
            )
        status, sg0, sg2, sg4 = struct.unpack(">Hhhh", first)
        sg1, sg3, sg5 = struct.unpack(">hhh", second)
        if status:
            raise DeviceError(f"ATI Net CAN: {status_text(status)}; operation stopped")
        return np.array([sg0, sg1, sg2, sg3, sg4, sg5], dtype=np.float64)

    def wrench(self) -> Wrench:
        """Tared wrench now: forces in N, torques in N·mm."""
        ft = self.matrix @ (self.read_gauges() - self.bias)
        f_scale = FORCE_UNITS[self.units[0]][1] / self.counts[0]
        t_scale = TORQUE_UNITS[self.units[1]][1] / self.counts[1]
        f, t = ft[:3] * f_scale, ft[3:] * t_scale
        return Wrench(time.monotonic(), *map(float, f), *map(float, t))

    def describe(self) -> dict[str, str]:
        return {
            "device": f"ATI Net CAN OEM on {self.interface}:{self.channel} base {self.base:#x}",
            "firmware": self.firmware,
            "units": f"{FORCE_UNITS[self.units[0]][0]}, {TORQUE_UNITS[self.units[1]][0]}",
        }
