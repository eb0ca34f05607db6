"""The OPC UA face of the production service (asyncua), the wire a PLC or MES drives it by.

Address space, in the namespace ``urn:touch2insert:cell`` under ``Objects/Cell``:

- ``Status``: ``State`` (PackML state name), ``StateCurrent`` (PackTags number), ``UnitMode``,
  ``UnitModeCurrent``, ``ExecuteState`` (the insertion cycle's state within Execute),
  ``AllowedCommands`` (names), ``StopReason`` (the last abort's cause), ``LastCommand``.
- ``Recipes``: ``Available`` (names a job may use), ``Loaded`` (the recipe the cell is open on).
- ``Jobs``: ``Current`` (JSON of the running job), ``List`` (JSON of the last jobs).
- ``Admin``: ``ProdProcessedCount``, ``ProdGoodCount``, ``ProdDefectiveCount`` (PackTags
  admin counters, production mode only), ``FailedByKind`` and ``FailedByCause`` (JSON).
- ``Results``: ``Last`` (JSON of the newest part), ``Recent`` (JSON list, newest first).
- Methods on ``Cell``: ``Reset``, ``Start``, ``Stop``, ``Hold``, ``Unhold``, ``Suspend``,
  ``Unsuspend``, ``Abort``, ``Clear`` (no input; output the state entered), ``SetUnitMode``
  (name), ``StoreJob`` (recipe, quantity → job id), ``StartJob`` (job id: Reset if needed
  is the caller's; Start when Idle), ``AbortJob`` (job id), ``JobResults`` (job id → JSON of
  the job and its parts in order).
- An event (BaseEventType, severity 800, source ``Cell``) for every abort, its message the
  stop reason.

A command the PackML model refuses returns ``BadInvalidState``, bad job input
``BadInvalidArgument``; the reason is in ``Status.LastCommand`` as well.
"""

from __future__ import annotations

import asyncio
import contextvars
import json
import logging
from typing import Any

from asyncua import Server, ua

from cell.errors import CellError
from cell.production.packml import Command, CommandRefused, UnitMode
from cell.production.service import ProductionService

NAMESPACE = "urn:touch2insert:cell"
DEFAULT_ENDPOINT = "opc.tcp://127.0.0.1:4840"
#: who made the request being served (set by the permission check of a secure endpoint)
CALLER: contextvars.ContextVar[str] = contextvars.ContextVar("caller", default="anonymous")

log = logging.getLogger(__name__)


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


class CellServer:
    """Serves ``service`` at ``endpoint``; ``security`` configures a secure endpoint (see
    :mod:`cell.production.opcua_security`), None serves anonymously (loopback only)."""

    def __init__(self, service: ProductionService, endpoint: str = DEFAULT_ENDPOINT,
                 security=None, recent: int = 20):  # fmt: skip
        self.service, self.endpoint, self.security, self.recent = (
            service,
            endpoint,
            security,
            recent,
        )
        self.server = Server(user_manager=security.user_manager() if security else None)
        self.nodes: dict[str, Any] = {}
        self._written: dict[str, Any] = {}
        self._dirty: asyncio.Event | None = None
        self._aborts_seen = service.aborts
        self._updater: asyncio.Task | None = None
        self._listener = None

    async def start(self) -> None:
        """Build the address space and start listening."""
        await self.server.init()
        self.server.set_endpoint(self.endpoint)
        self.server.set_server_name(f"touch2insert cell {self.service.cell_name}")
        if self.security is not None:
            await self.security.apply(self.server)
        else:
            self.server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        idx = await self.server.register_namespace(NAMESPACE)
        cell = await self.server.nodes.objects.add_object(idx, "Cell")
        self.cell_node = cell
        await cell.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
        await self._variables(idx, cell)
        await self._methods(idx, cell)
        self.events = await self.server.get_event_generator(emitting_node=cell)
        self.events.event.Severity = 800
        loop = asyncio.get_running_loop()
        self._dirty = asyncio.Event()
        self._listener = lambda _what: loop.call_soon_threadsafe(self._dirty.set)
        self.service.listeners.append(self._listener)
        await self._publish()
        await self.server.start()
        self._updater = asyncio.create_task(self._update_forever())

    async def stop(self) -> None:
        if self._listener in self.service.listeners:
            self.service.listeners.remove(self._listener)
        if self._updater is not None:
            self._updater.cancel()
        await self.server.stop()

    async def _variables(self, idx: int, cell) -> None:
        layout = {
            "Status": [("State", ua.VariantType.String), ("StateCurrent", ua.VariantType.Int32),
                       ("UnitMode", ua.VariantType.String),
                       ("UnitModeCurrent", ua.VariantType.Int32),
                       ("ExecuteState", ua.VariantType.String),
                       ("AllowedCommands", ua.VariantType.String),
                       ("StopReason", ua.VariantType.String),
                       ("LastCommand", ua.VariantType.String)],
            "Recipes": [("Available", ua.VariantType.String), ("Loaded", ua.VariantType.String)],
            "Jobs": [("Current", ua.VariantType.String), ("List", ua.VariantType.String)],
            "Admin": [("ProdProcessedCount", ua.VariantType.Int32),
                      ("ProdGoodCount", ua.VariantType.Int32),
                      ("ProdDefectiveCount", ua.VariantType.Int32),
                      ("FailedByKind", ua.VariantType.String),
                      ("FailedByCause", ua.VariantType.String)],
            "Results": [("Last", ua.VariantType.String), ("Recent", ua.VariantType.String)],
        }  # fmt: skip
        arrays = {"Status/AllowedCommands", "Recipes/Available"}
        for folder, names in layout.items():
            parent = await cell.add_object(idx, folder)
            for name, vtype in names:
                key = f"{folder}/{name}"
                initial = [] if key in arrays else (0 if vtype is ua.VariantType.Int32 else "")
                self.nodes[key] = (await parent.add_variable(idx, name, ua.Variant(initial, vtype)),
                                   vtype)  # fmt: skip

    async def _methods(self, idx: int, cell) -> None:
        for cmd in Command:
            await cell.add_method(idx, cmd.name.title(), self._command_method(cmd), [],
                                  [ua.VariantType.String])  # fmt: skip
        await cell.add_method(idx, "SetUnitMode", self._set_mode, [ua.VariantType.String], [])
        await cell.add_method(idx, "StoreJob", self._store_job,
                              [ua.VariantType.String, ua.VariantType.Int32],
                              [ua.VariantType.Int32])  # fmt: skip
        await cell.add_method(idx, "StartJob", self._start_job, [ua.VariantType.Int32],
                              [ua.VariantType.String])  # fmt: skip
        await cell.add_method(idx, "AbortJob", self._abort_job, [ua.VariantType.Int32], [])
        await cell.add_method(idx, "JobResults", self._job_results, [ua.VariantType.Int32],
                              [ua.VariantType.String])  # fmt: skip

    # ------------------------------------------------------------------ methods

    def _refused(self, code: int, message: str) -> ua.StatusCode:
        self.service.last_command = f"refused: {message}"
        log.warning("refused: %s", message)
        if self._dirty is not None:
            self._dirty.set()
        return ua.StatusCode(code)

    def _command_method(self, cmd: Command):
        async def call(parent, *args):
            try:
                state = self.service.command(cmd, CALLER.get())
            except CommandRefused as exc:
                return self._refused(ua.StatusCodes.BadInvalidState, str(exc))
            return [ua.Variant(state.value, ua.VariantType.String)]

        return call

    async def _set_mode(self, parent, mode: ua.Variant):
        try:
            self.service.set_mode(UnitMode[str(mode.Value).upper()], CALLER.get())
        except KeyError:
            names = ", ".join(m.name.title() for m in UnitMode)
            return self._refused(ua.StatusCodes.BadInvalidArgument,
                                 f"unit mode {mode.Value!r} is not one of {names}")  # fmt: skip
        except CommandRefused as exc:
            return self._refused(ua.StatusCodes.BadInvalidState, str(exc))
        return []

    async def _store_job(self, parent, recipe: ua.Variant, quantity: ua.Variant):
        try:
            job = self.service.store_job(str(recipe.Value), int(quantity.Value))
        except CellError as exc:
            return self._refused(ua.StatusCodes.BadInvalidArgument, f"StoreJob: {exc}")
        return [ua.Variant(job.id, ua.VariantType.Int32)]

    async def _start_job(self, parent, job_id: ua.Variant):
        try:
            state = self.service.start_job(int(job_id.Value), CALLER.get())
        except CommandRefused as exc:
            return self._refused(ua.StatusCodes.BadInvalidState, f"StartJob: {exc}")
        except CellError as exc:
            return self._refused(ua.StatusCodes.BadInvalidArgument, f"StartJob: {exc}")
        return [ua.Variant(state.value, ua.VariantType.String)]

    async def _abort_job(self, parent, job_id: ua.Variant):
        try:
            self.service.abort_job(int(job_id.Value), CALLER.get())
        except CommandRefused as exc:
            return self._refused(ua.StatusCodes.BadInvalidState, f"AbortJob: {exc}")
        except CellError as exc:
            return self._refused(ua.StatusCodes.BadInvalidArgument, f"AbortJob: {exc}")
        return []

    async def _job_results(self, parent, job_id: ua.Variant):
        try:
            job = self.service.store.job(int(job_id.Value))
        except CellError as exc:
            return self._refused(ua.StatusCodes.BadInvalidArgument, f"JobResults: {exc}")
        parts = self.service.store.results(limit=job.quantity, job_id=job.id)
        return [ua.Variant(_json({"job": job.as_dict(), "parts": parts[::-1]}),
                           ua.VariantType.String)]  # fmt: skip

    # ------------------------------------------------------------------ publishing

    async def _update_forever(self) -> None:
        assert self._dirty is not None
        while True:
            try:
                await asyncio.wait_for(self._dirty.wait(), timeout=1.0)
            except TimeoutError:
                pass  # a periodic refresh: counters of a store another process wrote
            self._dirty.clear()
            try:
                await self._publish()
            except Exception:  # a failed refresh is retried on the next change
                log.exception("publishing the cell's state failed")

    async def _publish(self) -> None:
        snap = self.service.snapshot()
        counters = snap["counters"]
        recent = self.service.store.results(self.recent)
        values = {
            "Status/State": snap["state"],
            "Status/StateCurrent": snap["state_number"],
            "Status/UnitMode": snap["mode"],
            "Status/UnitModeCurrent": snap["mode_number"],
            "Status/ExecuteState": snap["execute_state"],
            "Status/AllowedCommands": snap["allowed"],
            "Status/StopReason": snap["stop_reason"],
            "Status/LastCommand": snap["last_command"],
            "Recipes/Available": self.service.recipes(),
            "Recipes/Loaded": snap["recipe"],
            "Jobs/Current": _json(snap["job"]),
            "Jobs/List": _json([j.as_dict() for j in self.service.store.jobs(limit=20)]),
            "Admin/ProdProcessedCount": counters["produced"],
            "Admin/ProdGoodCount": counters["good"],
            "Admin/ProdDefectiveCount": counters["failed"],
            "Admin/FailedByKind": _json(counters["failed_by_kind"]),
            "Admin/FailedByCause": _json(counters["failed_by_cause"]),
            "Results/Last": _json(recent[0] if recent else None),
            "Results/Recent": _json(recent),
        }
        for key, value in values.items():
            if self._written.get(key) != value:
                node, vtype = self.nodes[key]
                await node.write_value(ua.Variant(value, vtype))
                self._written[key] = value
        if snap["aborts"] != self._aborts_seen:
            self._aborts_seen = snap["aborts"]
            self.events.event.Message = ua.LocalizedText(f"aborted: {snap['stop_reason']}")
            await self.events.trigger()
