"""`cell serve`'s process: the production service and its OPC UA server in one event loop,
until SIGTERM or Ctrl-C, which stop it cleanly (a running cycle goes to its safe state)."""

from __future__ import annotations

import asyncio
import ipaddress
import signal
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

from cell.errors import CellError
from cell.production.opcua_server import DEFAULT_ENDPOINT, CellServer
from cell.production.service import ProductionService
from cell.production.store import ProductionStore

DATABASE_NAME = "production.sqlite"


@dataclass(frozen=True)
class ServeOptions:
    """What `cell serve` runs: the cell, where it listens, where it keeps its state."""

    cell: str | Path
    endpoint: str = DEFAULT_ENDPOINT
    state_dir: Path = Path("production")
    log_dir: Path = Path("logs")
    seed: int = 0
    estimator: str | None = None
    security: object | None = None  # an opcua_security.Security, or None: anonymous
    min_free_mb: float = 500.0  # hold before a part when the log disk has less free
    retention: object | None = None  # a cell.logs.retention.RetentionPolicy, applied per part


def endpoint_host(endpoint: str) -> str:
    """The host of an ``opc.tcp://host:port[/path]`` endpoint; a clear error otherwise."""
    url = urlparse(endpoint)
    if url.scheme != "opc.tcp" or not url.hostname or url.port is None:
        raise CellError(f"endpoint {endpoint!r} is not opc.tcp://HOST:PORT")
    return url.hostname


def is_loopback(host: str) -> bool:
    """True for an address (or name) that only this machine reaches."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return all(ipaddress.ip_address(info[4][0]).is_loopback
                       for info in socket.getaddrinfo(host, None))  # fmt: skip
        except OSError:
            return False


def check_exposure(options: ServeOptions) -> None:
    """Refuse to serve anonymously on an address other machines reach."""
    host = endpoint_host(options.endpoint)
    if options.security is None and not is_loopback(host):
        raise CellError(
            f"endpoint {options.endpoint}: {host} is reachable from other machines; serving "
            "beyond loopback needs --users FILE and --cert-dir DIR (Basic256Sha256 "
            "sign-and-encrypt, no anonymous access)"
        )


async def serve_until_stopped(
    options: ServeOptions, ready: Callable[[ProductionService], None] | None = None
) -> None:
    """Serve until SIGTERM or SIGINT; ``ready`` is called once the server listens."""
    check_exposure(options)
    store = ProductionStore(Path(options.state_dir) / DATABASE_NAME)
    service = ProductionService(options.cell, store, options.log_dir, options.seed,
                                options.estimator, options.min_free_mb,
                                options.retention)  # fmt: skip
    server = CellServer(service, options.endpoint, options.security)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    service.start()
    started = False
    try:
        try:
            await server.start()
        except OSError as exc:
            raise CellError(f"cannot listen at {options.endpoint}: {exc}") from exc
        started = True
        if ready is not None:
            ready(service)
        await stop.wait()
    finally:
        await loop.run_in_executor(None, service.close)
        if started:
            await server.stop()
        store.close()
