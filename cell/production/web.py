"""The operator's page: the served cell in a browser (Starlette, in `cell serve`'s event loop).

Routes:

- ``GET /``: the page (one HTML file, plain JavaScript, no build step);
- ``GET /api/state``: the service's snapshot, the last results and who is signed in;
- ``GET /api/events``: server-sent events: a ``state`` event (the whole document) when
  anything but the cycle's state changed, a small ``cycle`` event when only that did (a
  cycle enters about eight states a part), and a ``beat`` every second, so the page can show
  *stale* when the beats stop;
- ``POST /api/login`` (form ``name``, ``password``), ``POST /api/logout``: sessions are random
  tokens in an HttpOnly, SameSite=Strict cookie, expiring after ``session_hours``;
- ``POST /api/command/{Command}``, ``POST /api/jobs`` (``recipe``, ``quantity``): operators
  only (401 without a session, 403 for a viewer, 409 when the PackML model refuses);
- ``GET /api/image/{peg|hole}``: the last touch's tactile image, PNG;
- ``GET /api/overlay``: the last estimate drawn on the hole image, in its pixels
  (:mod:`cell.production.overlay`), or 404 before one;
- ``GET /audit/{run_id}``: the audit report of a part's log (``cell audit --report``),
  generated on first request and cached.

Without a users file nobody can sign in: the page shows everything and commands nothing.
Every command is logged with who gave it, as the OPC UA side does.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import time
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Route

from cell.errors import CellError
from cell.production.packml import Command, CommandRefused
from cell.production.service import ProductionService
from cell.production.users import User, Users

PAGE = Path(__file__).with_name("web_page.html")
COOKIE = "t2i_session"
#: the span the page's OEE covers (h)
SHIFT_HOURS = 8.0
#: the least time (s) between two state events of one stream: a burst of changes (a cycle's
#: states, a result) is sent as one document
MIN_EVENT_INTERVAL_S = 0.25


class Sessions:
    """Signed-in users by random token; a session ends after ``ttl_s`` seconds."""

    def __init__(self, ttl_s: float = 8 * 3600):
        self.ttl_s = ttl_s
        self._by_token: dict[str, tuple[User, float]] = {}

    def open(self, user: User) -> str:
        token = secrets.token_urlsafe(32)
        self._by_token[token] = (user, time.monotonic() + self.ttl_s)
        return token

    def user(self, token: str | None) -> User | None:
        entry = self._by_token.get(token or "")
        if entry is None:
            return None
        if time.monotonic() > entry[1]:
            del self._by_token[token]
            return None
        return entry[0]

    def close(self, token: str | None) -> None:
        self._by_token.pop(token or "", None)


def _results(service: ProductionService, n: int = 20) -> list[dict[str, Any]]:
    rows = service.store.results(n)
    for row in rows:
        row["audit"] = f"/audit/{row['run_id']}" if row["outcome"] != "success" else None
    return rows


def parts_per_minute(rows: list[dict[str, Any]]) -> float | None:
    """Parts per minute over the newest results (their finish stamps), None below two."""
    from datetime import datetime

    stamps = sorted(datetime.fromisoformat(r["finished"]) for r in rows if r.get("finished"))
    if len(stamps) < 2:
        return None
    span = (stamps[-1] - stamps[0]).total_seconds()
    return 60.0 * (len(stamps) - 1) / span if span > 0 else None


def create_app(service: ProductionService, users: Users | None, audit_dir: Path,
               session_hours: float = 8.0) -> Starlette:  # fmt: skip
    """The page's application over ``service``."""
    return _Page(service, users, audit_dir, Sessions(session_hours * 3600)).app()


class _Page:
    """The route handlers and what they share: the service, users, sessions, event streams."""

    def __init__(self, service: ProductionService, users: Users | None, audit_dir: Path,
                 sessions: Sessions):  # fmt: skip
        self.service, self.users, self.audit_dir, self.sessions = (
            service,
            users,
            audit_dir,
            sessions,
        )
        self.subscribers: set[asyncio.Queue] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._version = 0  # counts the service's changes
        self._shared: tuple[int, str] | None = None  # (version, the event streams' document)
        service.listeners.append(self._changed)

    def app(self) -> Starlette:
        return Starlette(routes=[
            Route("/", self.page),
            Route("/api/state", self.state),
            Route("/api/events", self.events),
            Route("/api/login", self.login, methods=["POST"]),
            Route("/api/logout", self.logout, methods=["POST"]),
            Route("/api/command/{name}", self.command, methods=["POST"]),
            Route("/api/jobs", self.store_job, methods=["POST"]),
            Route("/api/image/{kind}", self.image),
            Route("/api/overlay", self.overlay),
            Route("/audit/{run_id}", self.audit),
        ])  # fmt: skip

    def _changed(self, what: str) -> None:  # on the thread that changed the service
        if what != "cycle":
            self._version += 1
        if self.loop is not None:
            for q in list(self.subscribers):
                self.loop.call_soon_threadsafe(q.put_nowait, what)

    def who(self, request: Request) -> User | None:
        return self.sessions.user(request.cookies.get(COOKIE))

    def state_doc(self, request: Request | None) -> dict[str, Any]:
        """The page's document; with ``request``, who is signed in on it (the event stream
        has none: its cookie is the one it was opened with, before any sign-in)."""
        from datetime import UTC, datetime, timedelta

        from cell.production.shift import shift_report

        results = _results(self.service)
        snap = self.service.snapshot()
        since = (datetime.now(UTC) - timedelta(hours=SHIFT_HOURS)).isoformat()
        shift = shift_report(self.service.store, since)
        snap.update(
            results=results,
            parts_per_minute=parts_per_minute(results),
            shift={k: shift[k] for k in ("availability", "performance", "quality", "oee")},
            images=self.service.image_versions(),
            wrench=self.service.last_wrench,
            server_time=time.time(),
        )
        if request is not None:  # the page's first read: also what its job form offers
            snap["recipes"] = self.service.recipes()
            user = self.who(request)
            snap["user"] = None if user is None else {"name": user.name, "role": user.role}
            snap["sign_in"] = self.users is not None
        return snap

    def shared_doc(self) -> str:
        """The event streams' document as JSON, built once per change however many pages
        are open (it is the same for all: a stream carries no sign-in)."""
        version = self._version  # read first: a change while building makes it stale
        if self._shared is None or self._shared[0] != version:
            self._shared = (version, json.dumps(self.state_doc(None), default=str))
        return self._shared[1]

    async def page(self, request: Request) -> Response:
        return HTMLResponse(PAGE.read_text())

    async def state(self, request: Request) -> Response:
        return JSONResponse(self.state_doc(request))

    async def events(self, request: Request) -> Response:
        self.loop = asyncio.get_running_loop()
        queue: asyncio.Queue = asyncio.Queue()
        self.subscribers.add(queue)

        async def stream():
            try:
                yield f"event: state\ndata: {self.shared_doc()}\n\n"
                while True:
                    try:
                        changes = {await asyncio.wait_for(queue.get(), timeout=1.0)}
                        await asyncio.sleep(MIN_EVENT_INTERVAL_S)
                        while not queue.empty():
                            changes.add(queue.get_nowait())
                        if changes == {"cycle"}:
                            cycle = json.dumps({"execute_state": self.service.execute_state()})
                            yield f"event: cycle\ndata: {cycle}\n\n"
                        else:
                            yield f"event: state\ndata: {self.shared_doc()}\n\n"
                    except TimeoutError:
                        yield f"event: beat\ndata: {time.time()}\n\n"
            finally:
                self.subscribers.discard(queue)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store"})  # fmt: skip

    async def login(self, request: Request) -> Response:
        form = await request.form()
        name, password = str(form.get("name")), str(form.get("password"))
        user = self.users.authenticate(name, password) if self.users else None
        if user is None:
            return JSONResponse({"error": "wrong name or password"}, status_code=401)
        response = JSONResponse({"name": user.name, "role": user.role})
        response.set_cookie(COOKIE, self.sessions.open(user), httponly=True, samesite="strict",
                            secure=request.url.scheme == "https")  # fmt: skip
        return response

    async def logout(self, request: Request) -> Response:
        self.sessions.close(request.cookies.get(COOKIE))
        response = JSONResponse({})
        response.delete_cookie(COOKIE)
        return response

    def operator(self, request: Request) -> User | Response:
        """The signed-in operator, or the refusal to send (401 nobody, 403 a viewer)."""
        user = self.who(request)
        if user is None:
            return JSONResponse({"error": "sign in first"}, status_code=401)
        if not user.may_command:
            return JSONResponse({"error": f"{user.name} is a viewer: viewers command nothing"},
                                status_code=403)  # fmt: skip
        return user

    async def command(self, request: Request) -> Response:
        user = self.operator(request)
        if isinstance(user, Response):
            return user
        name = request.path_params["name"].upper()
        if name not in Command.__members__:
            return JSONResponse({"error": f"no command {name.title()}"}, status_code=404)
        try:
            state = self.service.command(Command[name], f"{user.name} (web, {user.role})")
        except CommandRefused as exc:
            self.service.last_command = f"refused: {exc}"
            return JSONResponse({"error": str(exc)}, status_code=409)
        return JSONResponse({"state": state.value})

    async def store_job(self, request: Request) -> Response:
        user = self.operator(request)
        if isinstance(user, Response):
            return user
        form = await request.form()
        try:
            job = self.service.store_job(str(form.get("recipe")), int(str(form.get("quantity"))))
        except (CellError, ValueError) as exc:
            return JSONResponse({"error": f"job refused: {exc}"}, status_code=400)
        return JSONResponse(job.as_dict())

    async def image(self, request: Request) -> Response:
        png = self.service.last_image_png(request.path_params["kind"])
        if png is None:
            return Response(status_code=404)
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def overlay(self, request: Request) -> Response:
        if self.service.last_overlay is None:
            return JSONResponse({"error": "no estimate yet"}, status_code=404)
        return JSONResponse(self.service.last_overlay, headers={"Cache-Control": "no-store"})

    async def audit(self, request: Request) -> Response:
        run_id = request.path_params["run_id"]
        row = self.service.store.part(run_id)
        if row is None or not row["log"]:
            return JSONResponse({"error": f"no finished part with run id {run_id}"}, 404)
        folder = self.audit_dir / run_id
        page_path = folder / "report.html"
        if not page_path.exists():
            from cell.logs.report import write_report

            log = self.service.log_dir / row["log"]
            await asyncio.get_running_loop().run_in_executor(None, write_report, log, folder)
        return FileResponse(page_path)


def embedded_server(app: Starlette, host: str, port: int, tls: tuple[Path, Path] | None = None):
    """A uvicorn server for ``app`` to run as a task of the caller's event loop; the caller
    owns the signals (``cell serve`` stops everything on SIGTERM)."""
    import contextlib

    import uvicorn

    class _Embedded(uvicorn.Server):
        @contextlib.contextmanager
        def capture_signals(self):
            yield

    ssl = {"ssl_certfile": str(tls[0]), "ssl_keyfile": str(tls[1])} if tls else {}
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off",
                            **ssl)  # fmt: skip
    return _Embedded(config)
