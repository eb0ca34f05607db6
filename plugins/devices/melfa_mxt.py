"""Mitsubishi MELFA real-time external control (MXT) over UDP.

One 196-byte little-endian ``MXTCMD`` datagram per controller cycle (3.5 ms on CR800,
7.1 ms on CR750), as laid out in Mitsubishi's public ROS 2 driver (``rt_exc_def.hpp``):
u16 Command (0 NULL, 1 MOVE, 255 END), u16 SendType, u16 RecvType, u16 reserve; a 40-byte
union (POSE: 8 × f32 x, y, z mm; a, b, c rad; l1, l2; then u32 sflg1, sflg2); u16 SendIOType,
RecvIOType, BitTop, BitMask, IoData, TCount; u32 CCount; three monitor blocks (u16 type,
u16 reserve, 40-byte union). Poses are mm and radians on the wire, mm and degrees here.
The receive timeout is two cycles; ``max_lost`` lost packets in a row mark the robot down.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass, field

from cell.errors import DeviceError, DeviceTimeoutError

LAYOUT = "<HHHH8fII6HI" + "HH8fII" * 3
SIZE = struct.calcsize(LAYOUT)
assert SIZE == 196
NULL, MOVE, END = 0, 1, 255
POSE, JOINT, PULSE = 1, 2, 3
CYCLE_S = {"CR800": 0.0035, "CR750": 0.00711}


@dataclass
class MxtPacket:
    """One MXTCMD; ``data`` is the 8-value union (POSE: mm, mm, mm, rad, rad, rad, l1, l2)."""

    command: int = NULL
    send_type: int = 0
    recv_type: int = POSE
    data: tuple[float, ...] = (0.0,) * 8
    flags: tuple[int, int] = (0, 0)
    io: tuple[int, ...] = (0,) * 6  # SendIOType, RecvIOType, BitTop, BitMask, IoData, TCount
    ccount: int = 0
    monitors: list[tuple[int, tuple[float, ...], tuple[int, int]]] = field(
        default_factory=lambda: [(0, (0.0,) * 8, (0, 0))] * 3
    )

    def encode(self) -> bytes:
        values = [
            self.command,
            self.send_type,
            self.recv_type,
            0,
            *self.data,
            *self.flags,
            *self.io,
            self.ccount,
        ]
        for kind, data, flags in self.monitors:
            values += [kind, 0, *data, *flags]
        return struct.pack(LAYOUT, *values)

    @classmethod
    def decode(cls, raw: bytes) -> MxtPacket:
        if len(raw) != SIZE:
            raise DeviceError(f"MXT packet must be {SIZE} bytes, got {len(raw)}")
        v = struct.unpack(LAYOUT, raw)
        if not all(math.isfinite(x) for x in v[4:12]):
            raise DeviceError("MXT reply carries a non-finite pose (damaged packet)")
        mons = []
        for i in range(3):
            b = 21 + i * 12
            mons.append((v[b], tuple(v[b + 2 : b + 10]), (v[b + 10], v[b + 11])))
        return cls(v[0], v[1], v[2], tuple(v[4:12]), (v[12], v[13]), tuple(v[14:20]), v[20], mons)


def pose_to_wire(x_mm, y_mm, z_mm, a_deg, b_deg, c_deg) -> tuple[float, ...]:
    return (
        x_mm,
        y_mm,
        z_mm,
        math.radians(a_deg),
        math.radians(b_deg),
        math.radians(c_deg),
        0.0,
        0.0,
    )


def pose_from_wire(data: tuple[float, ...]) -> tuple[float, ...]:
    x, y, z, a, b, c = data[:6]
    return (x, y, z, math.degrees(a), math.degrees(b), math.degrees(c))


class MelfaRealtime:
    """A real-time external control client: one request, one reply, every cycle."""

    def __init__(
        self,
        host: str,
        port: int = 10000,
        controller: str = "CR800",
        max_lost: int = 100,
        recv_timeout_s: float | None = None,
    ):
        if controller not in CYCLE_S:
            raise DeviceError(f"unknown MELFA controller {controller!r}; known {sorted(CYCLE_S)}")
        self.address = (host, port)
        self.cycle_s = CYCLE_S[controller]
        self.recv_timeout_s = recv_timeout_s or 2 * self.cycle_s  # the driver waits two cycles
        self.max_lost = max_lost
        self.lost = 0
        self.lost_total = 0
        self.late_total = 0  # replies that came after their cycle (discarded, by CCount)
        self.count = 0
        self.sock: socket.socket | None = None

    def connect(self, attempts: int = 10) -> tuple[float, ...]:
        """Open the socket and wait for the controller to answer a NULL command."""
        if self.sock is not None:
            self.sock.close()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(self.recv_timeout_s)
        self.lost = 0
        for _ in range(attempts):
            try:
                return self.exchange_null()
            except DeviceTimeoutError:
                continue
        raise DeviceError(
            f"MELFA {self.address[0]}:{self.address[1]}: no answer to {attempts} NULL packets "
            "(is the robot program running MXT 1?)"
        )

    def exchange(self, packet: MxtPacket) -> tuple[float, ...]:
        """Send one packet; the reply's pose (mm, degrees). Counts lost replies."""
        if self.sock is None:
            raise DeviceError("MELFA: not connected")
        self.count += 1
        packet.ccount = self.count
        self.sock.sendto(packet.encode(), self.address)
        deadline = time.monotonic() + self.recv_timeout_s
        while True:  # the reply to *this* packet: a late reply to an earlier one is skipped
            try:
                self.sock.settimeout(max(1e-4, deadline - time.monotonic()))
                raw, _ = self.sock.recvfrom(512)
            except TimeoutError:
                self.lost += 1
                self.lost_total += 1
                if self.lost >= self.max_lost:
                    raise DeviceError(
                        f"MELFA {self.address[0]}:{self.address[1]}: robot down "
                        f"({self.lost} lost packets in a row)"
                    ) from None
                raise DeviceTimeoutError(
                    f"MELFA: no reply within {self.recv_timeout_s * 1000:.1f} ms"
                ) from None
            except OSError as exc:
                raise DeviceError(f"MELFA {self.address[0]}:{self.address[1]}: {exc}") from exc
            reply = MxtPacket.decode(raw)
            if reply.ccount == packet.ccount:
                break
            self.late_total += 1
        self.lost = 0
        return pose_from_wire(reply.data)

    def send_hold(self, x_mm, y_mm, z_mm, a_deg, b_deg, c_deg) -> None:
        """Command the arm to hold at a pose without waiting for the reply (a stop must not
        wait on a link that may be dead; the reply, if any, is skipped by its CCount)."""
        if self.sock is None:
            return
        self.count += 1
        packet = MxtPacket(MOVE, POSE, POSE, pose_to_wire(x_mm, y_mm, z_mm, a_deg, b_deg, c_deg))
        packet.ccount = self.count
        try:
            self.sock.sendto(packet.encode(), self.address)
        except OSError as exc:
            raise DeviceError(f"MELFA {self.address[0]}:{self.address[1]}: {exc}") from exc

    def exchange_null(self) -> tuple[float, ...]:
        """A NULL command: the controller answers with its pose and does not move."""
        return self.exchange(MxtPacket(NULL, 0, POSE))

    def move(self, x_mm, y_mm, z_mm, a_deg, b_deg, c_deg) -> tuple[float, ...]:
        return self.exchange(
            MxtPacket(MOVE, POSE, POSE, pose_to_wire(x_mm, y_mm, z_mm, a_deg, b_deg, c_deg))
        )

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.sendto(MxtPacket(END, 0, 0).encode(), self.address)
            finally:
                self.sock.close()
                self.sock = None
