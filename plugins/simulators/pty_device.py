"""A serial device on a pty pair: the plugin opens ``port``, the simulator owns the master.

Subclasses implement :meth:`_run` (their thread); :meth:`unplug` closes the master like a
pulled USB adapter, :meth:`close` tears everything down. The thread is joined before the
master is closed, so its file descriptor number cannot be reused under a running thread.
"""

from __future__ import annotations

import os
import threading
import tty


class PtyDevice:
    def __init__(self) -> None:
        self.master, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)  # a serial line: no echo, no line editing
        tty.setraw(self.master)
        self.port = os.ttyname(self.slave_fd)
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def unplug(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        os.close(self.master)
        self.master = -1

    def close(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        for fd in (self.master, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
