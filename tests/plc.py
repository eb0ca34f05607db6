"""A PLC in the tests: an asyncua client that drives `cell serve` as a line would."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from typing import Any

from asyncua import Client, ua

from cell.production.opcua_server import NAMESPACE


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Plc:
    """Methods and variables of the cell's namespace by name (``"Status/State"``)."""

    def __init__(self, endpoint: str, secure=None):
        # the client's liveness probe waits as long as any request: by default it gives the
        # server 1 s, and a server starved that long on a loaded machine counts as lost
        self.client = Client(endpoint, timeout=30, watchdog_intervall=30)
        self.secure = secure  # an async callable that configures the client's security

    async def __aenter__(self) -> Plc:
        await self.connect()
        return self

    async def connect(self, deadline_s: float = 120.0) -> None:
        """Connect, retrying while the server starts (imports and warm-up take a while)."""
        end = time.monotonic() + deadline_s
        if self.secure is not None:
            await self.secure(self.client)
        while True:
            try:
                await self.client.connect()
                break
            except (OSError, TimeoutError):
                if time.monotonic() > end:
                    raise
                await asyncio.sleep(0.5)
        self.ns = await self.client.get_namespace_index(NAMESPACE)
        self.cell = await self.client.nodes.objects.get_child(f"{self.ns}:Cell")

    async def __aexit__(self, *exc) -> None:
        await self.client.disconnect()

    async def read(self, path: str) -> Any:
        node = await self.cell.get_child([f"{self.ns}:{p}" for p in path.split("/")])
        return await node.read_value()

    async def json(self, path: str) -> Any:
        return json.loads(await self.read(path))

    async def call(self, method: str, *args: ua.Variant) -> Any:
        return await self.cell.call_method(f"{self.ns}:{method}", *args)

    async def command(self, name: str) -> str:
        return await self.call(name)

    async def store_job(self, recipe: str, quantity: int) -> int:
        return await self.call("StoreJob", ua.Variant(recipe, ua.VariantType.String),
                               ua.Variant(quantity, ua.VariantType.Int32))  # fmt: skip

    async def start_job(self, job_id: int) -> str:
        return await self.call("StartJob", ua.Variant(job_id, ua.VariantType.Int32))

    async def wait_for(self, path: str, predicate, what: str, timeout_s: float = 300.0) -> Any:
        """Poll ``path`` until ``predicate(value)``; fail naming ``what`` with the last value.
        The deadline is generous: CI may share the cores."""
        end = time.monotonic() + timeout_s
        while True:
            value = await self.read(path)
            if predicate(value):
                return value
            if time.monotonic() > end:
                raise AssertionError(f"{what}: not within {timeout_s:.0f} s (last {value!r})")
            await asyncio.sleep(0.05)

    async def wait_state(self, state: str, timeout_s: float = 300.0) -> None:
        await self.wait_for("Status/State", lambda v: v == state, f"state {state}", timeout_s)
