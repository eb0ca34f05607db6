"""Live view: the run log's channels streamed to the Foxglove app over its WebSocket protocol.

Uses the ``foxglove-sdk`` package's server (default 127.0.0.1:8765) with the very schemas and
payloads written to the MCAP file, so a layout made for the logs works live. One server per
process, shared by every cycle; its own context keeps it apart from any other SDK use.
"""

from __future__ import annotations

import sys
from typing import Any

import foxglove

from cell.errors import LogError


class LiveView:
    """A Foxglove WebSocket server with one channel per run-log topic."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765):
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="touch2insert", host=host, port=port, context=self.context
            )
        except Exception as exc:  # port taken, bad host
            raise LogError(
                f"live view: cannot start the Foxglove server on {host}:{port} ({exc})"
            ) from exc
        self.host, self.port = host, self.server.port
        self.channels: dict[str, Any] = {}

    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
    ) -> None:
        if topic in self.channels:
            return
        schema = foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
        self.channels[topic] = foxglove.Channel(
            topic, schema=schema, message_encoding=message_encoding, context=self.context
        )

    def publish(self, topic: str, log_time_ns: int, payload: bytes) -> None:
        ch = self.channels.get(topic)
        if ch is not None:
            ch.log(payload, log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()


_SERVERS: dict[tuple[str, int], LiveView] = {}


def live_view(host: str, port: int) -> LiveView:
    """The process's live view on ``host:port`` (started on first use)."""
    key = (host, port)
    if key not in _SERVERS:
        view = _SERVERS[key] = LiveView(host, port)
        print(
            f"live view: open the Foxglove app, connect to ws://{view.host}:{view.port}",
            file=sys.stderr,
            flush=True,
        )
    return _SERVERS[key]
