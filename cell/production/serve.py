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
    web: str | None = None  # HOST:PORT of the operator's page, or None: no page
    tls: tuple[Path, Path] | None = None  # (certificate, key) files of the page's HTTPS
    users_file: Path | None = None  # the page's sign-in when OPC UA is anonymous (loopback)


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


def web_address(web: str) -> tuple[str, int]:
    """(host, port) of ``HOST:PORT``; a clear error otherwise."""
    host, sep, port = web.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CellError(f"--web {web!r} is not HOST:PORT (for example 127.0.0.1:8080)")
    return host, int(port)


def check_exposure(options: ServeOptions) -> None:
    """Refuse to serve anonymously (OPC UA) or in clear text (the page) on an address other
    machines reach."""
    host = endpoint_host(options.endpoint)
    if options.security is None and not is_loopback(host):
        raise CellError(
            f"endpoint {options.endpoint}: {host} is reachable from other machines; serving "
            "beyond loopback needs --users FILE and --cert-dir DIR (Basic256Sha256 "
            "sign-and-encrypt, no anonymous access)"
        )
    if options.web is not None:
        web_host, _ = web_address(options.web)
        if not is_loopback(web_host) and options.tls is None:
            raise CellError(
                f"--web {options.web}: {web_host} is reachable from other machines; the "
                "page is served beyond loopback only over HTTPS (--tls-cert, --tls-key)"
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
    started, web = False, None
    try:
        try:
            await server.start()
        except OSError as exc:
            raise CellError(f"cannot listen at {options.endpoint}: {exc}") from exc
        started = True
        web = await _start_web(options, service)
        if ready is not None:
            ready(service)
        await stop.wait()
    finally:
        if started and web is not None:
            await _stop_web(*web)
        await loop.run_in_executor(None, service.close)
        if started:
            await server.stop()
        store.close()


async def _stop_web(web, task, grace_s: float = 2.0) -> None:
    """Stop the page: open requests get ``grace_s``; the event streams never end by
    themselves, so they are cut after it."""
    web.should_exit = True
    try:
        await asyncio.wait_for(asyncio.shield(task), grace_s)
    except TimeoutError:
        web.force_exit = True
        await task


async def _start_web(options: ServeOptions, service: ProductionService):
    """Start the operator's page when asked: (uvicorn server, its task), or None."""
    if options.web is None:
        return None
    from cell.production.users import Users
    from cell.production.web import create_app, embedded_server

    host, port = web_address(options.web)
    users = options.security.users if options.security is not None else None
    if users is None and options.users_file is not None:
        users = Users(options.users_file)
    app = create_app(service, users, Path(options.state_dir) / "audits")
    web = embedded_server(app, host, port, options.tls)
    task = asyncio.create_task(web.serve())
    while not web.started:
        if task.done():  # it could not listen: say why
            task.result()
            raise CellError(f"the operator's page could not listen at {options.web}")
        await asyncio.sleep(0.05)
    return web, task
