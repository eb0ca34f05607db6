"""A MELFA controller in real-time external control mode, on UDP 127.0.0.1.

Answers every MXTCMD with the current pose, moving at most ``step_mm`` per cycle toward the
commanded one; ``silent`` stops answering (a controller that stops mid-move); END is
recorded. ``on_pose`` (the loopback world) sees every reached pose and may hold it back,
as a rigid contact does.
"""

from __future__ import annotations

import math
import socket
import threading
from collections.abc import Callable

from plugins.devices.melfa_mxt import END, MOVE, POSE, MxtPacket


class MelfaSimulator:
    def __init__(
        self,
        step_mm: float = 1.0,
        pose: tuple[float, ...] | None = None,
        on_pose: Callable[[list[float]], None] | None = None,
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.pose = list(pose or (300.0, 0.0, 400.0, math.pi, 0.0, math.pi, 0.0, 0.0))
        self.on_pose = on_pose
        self.step_mm = step_mm
        self.silent = False
        self.late_replies = 0  # the next N replies come 20 ms late (past the client's timeout)
        self.received: list[MxtPacket] = []
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop:
            try:
                raw, peer = self.sock.recvfrom(512)
            except (TimeoutError, OSError):
                continue
            pkt = MxtPacket.decode(raw)
            self.received.append(pkt)
            if pkt.command == END or self.silent:
                continue
            if pkt.command == MOVE and pkt.send_type == POSE:
                for i in range(3):
                    d = pkt.data[i] - self.pose[i]
                    self.pose[i] += max(-self.step_mm, min(self.step_mm, d))
                self.pose[3:6] = pkt.data[3:6]
                if self.on_pose is not None:
                    self.on_pose(self.pose)
            reply = MxtPacket(pkt.command, 0, POSE, tuple(self.pose), ccount=pkt.ccount)
            if self.late_replies > 0:  # this datagram is delayed on the wire; others are not
                self.late_replies -= 1
                threading.Timer(0.02, self._send_quietly, (reply.encode(), peer)).start()
                continue
            self.sock.sendto(reply.encode(), peer)

    def _send_quietly(self, data: bytes, peer) -> None:
        try:
            self.sock.sendto(data, peer)
        except OSError:  # closed meanwhile
            pass

    def close(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        self.sock.close()
