"""Robotiq 2F-85 / 2F-140 adaptive gripper over Modbus RTU (RS-485, 115200 8N1, slave 9).

Registers (Robotiq 2F instruction manual): commands from 1000 — byte 0 action request
(rACT bit 0, rGTO bit 3, rATR bit 4, rARD bit 5), byte 3 position request rPR (0 open …
255 closed), byte 4 speed rSP, byte 5 force rFR; status from 2000 — byte 0 gripper status
(gACT bit 0, gGTO bit 3, gSTA bits 4–5, gOBJ bits 6–7), byte 2 fault gFLT, byte 3 position
request echo, byte 4 position gPO, byte 5 current gCU. The gripper faults with "no
communication for 1 s" (gFLT 9) if it is not polled faster than 1 Hz: call :meth:`status`
at least that often: :meth:`start_keepalive` does so from a thread, sharing the bus under
a lock with the caller's requests.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from cell.errors import DeviceError, DeviceTimeoutError, GraspLostError
from plugins.devices.modbus_rtu import BadReplyError, ModbusRTU

COMMAND_REGISTER, STATUS_REGISTER = 1000, 2000
#: gFLT from which a fault is major: the gripper stops and only re-activation resets it
MAJOR_FAULT = 0x08
FAULTS = {
    0x05: "action delayed: activation must complete first",
    0x07: "the activation bit must be set before any action",
    0x08: "maximum operating temperature exceeded",
    0x09: "no communication for at least 1 s",
    0x0A: "under minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault",
    0x0D: "activation fault: check that nothing blocks the fingers",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}


@dataclass(frozen=True)
class GripperStatus:
    """Decoded status registers."""

    activated: bool  # gACT
    moving_requested: bool  # gGTO
    activation_state: int  # gSTA: 0 reset, 1 activating, 3 activated
    object_state: int  # gOBJ: 0 moving, 1 contact opening, 2 contact closing, 3 at position
    fault: int  # gFLT
    position_request: int
    position: int
    current: int

    @classmethod
    def decode(cls, data: bytes) -> GripperStatus:
        if len(data) != 6:
            raise DeviceError(f"gripper status must be 6 bytes, got {len(data)}")
        s = data[0]
        return cls(
            bool(s & 0x01),
            bool(s & 0x08),
            (s >> 4) & 0x03,
            (s >> 6) & 0x03,
            data[2] & 0x0F,
            data[3],
            data[4],
            data[5],
        )

    @property
    def object_detected(self) -> bool:
        return self.object_state in (1, 2)

    def fault_text(self) -> str:
        return FAULTS.get(self.fault, f"fault code {self.fault:#x}")


def command_bytes(
    activate: bool, go: bool, position: int = 0, speed: int = 0, force: int = 0
) -> bytes:
    """The 6 command bytes for registers 1000–1002."""
    for name, value in (("position", position), ("speed", speed), ("force", force)):
        if not 0 <= value <= 255:
            raise ValueError(f"{name} {value} outside 0–255")
    action = (0x01 if activate else 0) | (0x08 if go else 0)
    return bytes([action, 0, 0, position, speed, force])


#: tries of a status read before a damaged or missing reply counts as a failure
READ_ATTEMPTS = 3


class RobotiqGripper:
    """Activation, moves with object detection, status decoding and faults."""

    def __init__(self, port: str, slave: int = 9, timeout_s: float = 0.1):
        self.bus = ModbusRTU(port, 115200, timeout_s)
        self.slave = slave
        self._lock = threading.RLock()
        self._keepalive: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self.keepalive_error: str | None = None
        self.keepalive_failures = 0
        self.retried_reads = 0  # status reads repeated after a damaged or missing reply
        self._last_ok = time.monotonic()

    def connect(self) -> None:
        """Open the bus and activate a gripper that is not active, or in a major fault
        (:meth:`clear_major_fault`; 0x9 after a stall of this client)."""
        self.bus.open()
        st = self.status(raise_fault=False)  # answers, or raises naming the port and slave
        if self.clear_major_fault(st) is None and st.activation_state != 3:
            self.activate()

    def clear_major_fault(self, st: GripperStatus | None = None) -> GripperStatus | None:
        """Re-activate the gripper if it is in a major fault (gFLT ≥ 0x08, the manual's
        reset; 0x9: no communication for 1 s), judged on ``st`` or a fresh status read.
        Returns the status that showed the fault, None when there was none; a fault the
        re-activation does not clear raises. Activation opens and closes the fingers: only
        for an empty gripper free to move."""
        st = self.status(raise_fault=False) if st is None else st
        if st.fault < MAJOR_FAULT:
            return None
        self.activate()
        return st

    def close(self) -> None:
        self.stop_keepalive()
        with self._lock:
            self.bus.close()

    def start_keepalive(self, period_s: float = 0.2) -> None:
        """Poll the status every ``period_s`` (< 1 s) on a thread of its own, so the gripper
        never faults for silence. A failed poll does not end the polling: it is counted, kept
        in :attr:`keepalive_error` until a poll succeeds again, and :meth:`keepalive_age_s`
        tells how long the link has been without an answer."""
        self.stop_keepalive()
        self._keepalive_stop.clear()
        self.keepalive_error = None
        self.keepalive_failures = 0
        self._last_ok = time.monotonic()

        def poll() -> None:
            while not self._keepalive_stop.wait(period_s):
                try:
                    self.status()
                except DeviceError as exc:
                    self.keepalive_error = str(exc)
                    self.keepalive_failures += 1
                else:
                    self.keepalive_error = None
                    self._last_ok = time.monotonic()

        self._keepalive = threading.Thread(target=poll, daemon=True, name="gripper-keepalive")
        self._keepalive.start()

    def keepalive_age_s(self) -> float:
        """Seconds since the keepalive's last answered poll (0 when it is not running)."""
        return 0.0 if self._keepalive is None else time.monotonic() - self._last_ok

    def stop_keepalive(self) -> None:
        if self._keepalive is not None:
            self._keepalive_stop.set()
            self._keepalive.join(1.0)
            self._keepalive = None

    def _write_command(self, payload: bytes) -> None:
        with self._lock:
            self.bus.write_registers(self.slave, COMMAND_REGISTER, payload)

    def status(self, raise_fault: bool = True) -> GripperStatus:
        """The decoded status; a major fault raises DeviceError unless ``raise_fault`` is
        False (how :meth:`connect` finds a fault to clear)."""
        for attempt in range(READ_ATTEMPTS):  # a read is idempotent: a glitch is retried
            try:
                with self._lock:
                    data = self.bus.read_registers(self.slave, STATUS_REGISTER, 3)
                break
            except (BadReplyError, DeviceTimeoutError):
                self.retried_reads += 1
                if attempt == READ_ATTEMPTS - 1:
                    raise
        st = GripperStatus.decode(data)
        if raise_fault and st.fault >= MAJOR_FAULT:  # 0x05 and 0x07 are priority faults
            raise DeviceError(f"gripper fault {st.fault:#x}: {st.fault_text()}")
        return st

    def activate(self, timeout_s: float = 5.0, poll_s: float = 0.05) -> GripperStatus:
        self._write_command(command_bytes(False, False))
        self._write_command(command_bytes(True, False))
        return self._wait(lambda s: s.activation_state == 3, timeout_s, poll_s, "activation")

    def move(
        self,
        position: int,
        speed: int = 255,
        force: int = 150,
        timeout_s: float = 5.0,
        poll_s: float = 0.05,
    ) -> GripperStatus:
        """Move to ``position`` (0 open … 255 closed); returns the status when it stopped."""
        self._write_command(command_bytes(True, True, position, speed, force))
        return self._wait(lambda s: s.object_state != 0, timeout_s, poll_s, "move")

    def grasp(self, speed: int = 255, force: int = 150) -> bool:
        """Close; True when an object stopped the fingers (gOBJ 2)."""
        return self.move(255, speed, force).object_state == 2

    def release(self) -> None:
        self.move(0)

    def check_holding(self) -> None:
        """Raise :class:`GraspLostError` when a held object is no longer detected."""
        st = self.status()
        if st.object_state == 3 and st.position_request == 255:
            raise GraspLostError(f"gripper: object lost (fingers at {st.position}/255)")

    def _wait(self, done, timeout_s: float, poll_s: float, what: str) -> GripperStatus:
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if done(st):
                return st
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(f"gripper: {what} not finished within {timeout_s:.1f} s")
            time.sleep(poll_s)
