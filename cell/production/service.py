"""The production service: jobs of parts run on one cell under the PackML machine.

One worker thread does what each state asks and nothing else touches the cell:

- **Resetting** re-reads and validates the cell config and, when a recipe is loaded, opens
  the cell again (devices connected, plugins warmed up): a device still down fails the reset.
- **Starting** takes the job to run (one left running, else the oldest stored), re-validates
  its recipe file (a changed file is read again, a broken one refused) and opens the cell for
  it if the cell is not open on that recipe already.
- **Execute** runs one insertion cycle per part. A part whose process failed (estimate
  refused, force limit, jam) is a failed part and the job goes on; a fault of the machine
  (e-stop, a device or plugin error, a timeout, a lost grasp, a bug) aborts: Aborting →
  Aborted with the cycle's cause as the stop reason. The job's quantity done, Execute
  completes (Completing → Complete).
- **Holding, Suspending, Stopping** wait for the current cycle to finish (a cycle is never
  cut short, so the part is never left mid-insertion) and then complete.
- **Aborting** latches the e-stop, so a running cycle goes to its safe state at once
  (retract, release), then closes the cell (devices released); **Clearing** clears the latch.

Results, jobs and counters live in the :class:`ProductionStore`; the log of every part is
the ordinary MCAP log with its index line. ``listeners`` are told of every change on the
thread that made it, with what changed: ``"cycle"`` (only the cycle's state within Execute)
or ``"state"`` (anything else: PackML state, job, result, devices).
"""

from __future__ import annotations

import logging
import math
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cell.contracts import down, down_devices
from cell.errors import CellError
from cell.estop import EStop
from cell.failures import FailureKind
from cell.locate import available
from cell.logs import index as logindex
from cell.logs.retention import RetentionPolicy, prune
from cell.production.overlay import hole_image_overlay
from cell.production.packml import (
    Command,
    CommandRefused,
    PackMLMachine,
    State,
    UnitMode,
    allowed,
)
from cell.production.store import Job, ProductionStore
from cell.recipe import load_cell, load_recipe
from cell.runner import CycleResult, Runner, resolve_cell, resolve_recipe

log = logging.getLogger(__name__)

#: failures of the part, not of the machine: the job goes on with the next part
PART_FAILURES = frozenset({FailureKind.INSERTION, FailureKind.FORCE_LIMIT, FailureKind.ESTIMATION})
#: how many results the service keeps at hand for its readers
RECENT_RESULTS = 20
#: how often (s) the worker asks the open cell's plugins for their health while at rest
HEALTH_PERIOD_S = 2.0
#: the cell's plugin roles, in the order readers show them
ROLES = ("sensor", "robot", "estimator")


class ProductionService:
    """Runs jobs on the cell ``cell`` (a config name or path), logging to ``log_dir``."""

    def __init__(
        self,
        cell: str | Path,
        store: ProductionStore,
        log_dir: str | Path,
        seed: int = 0,
        estimator: str | None = None,
        min_free_mb: float = 500.0,
        retention: RetentionPolicy | None = None,
        free_bytes: Callable[[Path], int] | None = None,
    ):
        if not math.isfinite(min_free_mb) or min_free_mb < 0:
            raise CellError(f"min_free_mb must be a finite number ≥ 0, not {min_free_mb}")
        self.min_free_mb, self.retention = min_free_mb, retention
        self._free_bytes = free_bytes or (lambda path: shutil.disk_usage(path).free)
        self.cell_path = resolve_cell(cell)
        self.cell_name = load_cell(self.cell_path).name
        self.store, self.log_dir = store, Path(log_dir)
        self.seed, self.estimator = seed, estimator
        self.machine = PackMLMachine()
        self.estop = EStop()
        self.runner: Runner | None = None
        self.job: Job | None = None
        self.cycle_state = ""
        self.stop_reason = ""
        self.aborts = 0  # a counter readers watch to raise one alarm per abort
        self.last_command = ""
        self.listeners: list[Callable[[str], None]] = []
        #: told ``(cycle, state)`` of every state each cycle enters, on the worker thread
        self.cycle_observers: list[Callable[[int, str], None]] = []
        self._job_abort: str | None = None
        self._chosen: int | None = None  # the job StartJob named, run before the queue's
        self._cycle_index = 0  # the running cycle's index within its job (its seed index)
        self._images: dict[str, Any] = {}  # the last part's tactile images (RGB arrays)
        self._image_version = 0
        #: the last insertion's axial force against depth (≤ 200 samples; N, mm) and the
        #: recipe's mating force and force limit, for the page's plot; None before one
        self.last_wrench: dict[str, Any] | None = None
        #: the last estimate drawn on the hole image (:mod:`cell.production.overlay`)
        self.last_overlay: dict[str, Any] | None = None
        #: what each plugin (and the devices behind it) last reported: see :meth:`_probe`
        self.devices: dict[str, Any] = {"checked": None, "roles": []}
        self._probed_at = 0.0
        self._closing = False
        self.reconciled = self._reconcile()
        self.machine.listeners.append(self._state_entered)
        store.record_state(self.machine.current.value, self.machine.mode.name.title(), "started")
        self._thread = threading.Thread(target=self._work, name="production", daemon=True)

    # ------------------------------------------------------------------ what readers call

    def start(self) -> ProductionService:
        self._thread.start()
        return self

    def command(self, cmd: Command, who: str = "") -> State:
        """Apply a PackML command; raises :class:`CommandRefused` where it is not allowed."""
        who = who or "unknown"
        try:
            starting = cmd is Command.START and cmd in allowed(self.machine.current)
            if starting and self._next_job() is None:
                raise CommandRefused("Start needs a job: store one first (StoreJob)")
            state = self.machine.command(cmd)
        except CommandRefused as exc:
            self.store.record_command(who, cmd.name.title(), f"refused: {exc}")
            raise
        self.store.record_command(who, cmd.name.title(), state.value)
        self.last_command = f"{cmd.name.title()} by {who} → {state.value}"
        log.info("command %s", self.last_command)
        if cmd is Command.ABORT:
            self.stop_reason = f"Abort command ({who})"
            self.estop.request(who, "Abort command")
        return state

    def set_mode(self, mode: UnitMode, who: str = "") -> None:
        try:
            self.machine.set_mode(mode)
        except CommandRefused as exc:
            self.store.record_command(who or "unknown", f"SetUnitMode {mode.name.title()}",
                                      f"refused: {exc}")  # fmt: skip
            raise
        self.store.record_command(who or "unknown", f"SetUnitMode {mode.name.title()}", "set")
        self.last_command = f"unit mode {mode.name.title()} by {who or 'unknown'}"

    def recipes(self) -> list[str]:
        """The connector recipes a job may name (the user's folder, then shipped)."""
        return available("connectors")

    def store_job(self, recipe: str, quantity: int) -> Job:
        """Store a job of ``quantity`` parts of ``recipe``, validated now (and again when it
        starts: the file may change in between)."""
        load_recipe(resolve_recipe(recipe))
        job = self.store.add_job(recipe, quantity)
        self._changed()
        return job

    def start_job(self, job_id: int, who: str = "") -> State:
        """Run job ``job_id`` next and Start (the cell must be Idle: Reset it first)."""
        job = self.store.job(job_id)
        if job.state not in ("stored", "running"):
            raise CommandRefused(f"job {job_id} is {job.state}: only a stored job can start")
        self._chosen = job_id
        return self.command(Command.START, who)

    def abort_job(self, job_id: int, who: str = "") -> Job:
        """Abort a job: a stored one never runs; the running one ends after its current part."""
        job = self.store.job(job_id)
        reason = f"aborted by {who or 'unknown'}"
        if job.state == "stored":
            job = self.store.set_job_state(job_id, "aborted", reason)
        elif job.state == "running":
            self._job_abort = reason
        else:
            raise CommandRefused(f"job {job_id} is {job.state}: there is nothing to abort")
        self._changed()
        return job

    def snapshot(self) -> dict[str, Any]:
        """Everything a reader shows, as plain values."""
        state = self.machine.current
        job = self.job
        return {
            "cell": self.cell_name,
            "state": state.value,
            "state_number": state.number,
            "mode": self.machine.mode.name.title(),
            "mode_number": int(self.machine.mode),
            "allowed": [c.name.title() for c in allowed(state)],
            "execute_state": self.execute_state(),
            "stop_reason": self.stop_reason,
            "aborts": self.aborts,
            "last_command": self.last_command,
            "recipe": self.runner.recipe.name if self.runner is not None else "",
            "job": job.as_dict() if job is not None else None,
            "counters": self.store.counters(),
            "devices": self.devices,
        }

    def execute_state(self) -> str:
        """The cycle's state within Execute ("" in any other PackML state)."""
        return self.cycle_state if self.machine.current is State.EXECUTE else ""

    def close(self) -> None:
        """Stop the worker (a running cycle is e-stopped and secured) and close the cell."""
        self._closing = True
        self.estop.request("shutdown", "cell serve is shutting down")
        if self._thread.is_alive():
            self._thread.join(timeout=120)
        self._close_runner()

    # ------------------------------------------------------------------ the worker

    def _state_entered(self, state: State) -> None:
        if state is State.ABORTING:
            self.aborts += 1
        mode = self.machine.mode.name.title()
        self.store.record_state(state.value, mode, self.stop_reason if state.acting else "")
        self._changed()

    def _changed(self, what: str = "state") -> None:
        for listener in list(self.listeners):
            try:
                listener(what)
            except Exception:  # a reader's failure never stops production
                log.exception("listener failed")

    def _work(self) -> None:
        generation = self.machine.generation
        acts = {
            State.RESETTING: self._resetting,
            State.STARTING: self._starting,
            State.EXECUTE: self._execute_part,
            State.COMPLETING: self._completing,
            State.ABORTING: self._aborting,
            State.CLEARING: self.estop.reset,
        }
        while not self._closing:
            state = self.machine.current
            if not state.acting and state is not State.EXECUTE:
                generation = self.machine.wait_change(generation, 0.5)
                if time.monotonic() - self._probed_at >= HEALTH_PERIOD_S:
                    self._probe()
                continue
            try:
                acts.get(state, lambda: None)()
                if state is not State.EXECUTE:
                    self.machine.state_complete(state)
            except Exception as exc:  # whatever broke, the machine ends in Aborted, saying why
                self._fault(f"{state.value}: {exc}")
                if state is State.ABORTING:
                    self.machine.state_complete(State.ABORTING)

    def _probe(self) -> None:
        """Ask the open cell's plugins for their health (on the worker thread, which owns the
        cell) and keep it for readers: per role, its plugin, ok, and each device's line, a
        device that is down with its reason. A closed cell keeps what was last seen."""
        self._probed_at = time.monotonic()
        runner = self.runner
        if runner is None:
            return
        roles = []
        for role in ROLES:
            plugin = getattr(runner, role)
            try:
                report = plugin.health()
            except Exception as exc:  # a health call that fails is that plugin down
                report = {"ok": False, role: f"health check failed: {exc}"}
            roles.append(_role_status(role, plugin.plugin_name, report))
        self._set_devices(roles)

    def _set_devices(self, roles: list[dict[str, Any]]) -> None:
        devices = {"checked": time.time(), "roles": roles}
        changed = roles != self.devices["roles"]
        self.devices = devices
        if changed:
            self._changed()

    def _fault(self, reason: str) -> None:
        log.error("abort: %s", reason)
        self.stop_reason = reason
        try:
            self.machine.command(Command.ABORT)
        except CommandRefused:
            pass  # already aborting
        self.estop.request("fault", reason)

    def _resetting(self) -> None:
        load_cell(self.cell_path)  # a broken config fails the reset, naming file and field
        self.stop_reason = ""
        if self.runner is None and self.job is not None:
            self._open(resolve_recipe(self.job.recipe))

    def _next_job(self) -> Job | None:
        """The job StartJob named, if it is still runnable; else the queue's next."""
        if self._chosen is not None:
            job = self.store.job(self._chosen)
            if job.state in ("stored", "running"):
                return job
        return self.store.next_job()

    def _starting(self) -> None:
        job = self._next_job()
        self._chosen = None
        if job is None:
            raise CellError("no job to start")
        path = resolve_recipe(job.recipe)
        try:
            recipe = load_recipe(path)
        except CellError as exc:
            self.store.set_job_state(job.id, "aborted", f"recipe refused: {exc}")
            raise
        if self.runner is None or self.runner.recipe.content_hash() != recipe.content_hash():
            self._open(path)
        self.job = self.store.set_job_state(job.id, "running")
        self._job_abort = None
        self._changed()

    def _open(self, recipe_path: Path) -> None:
        self._close_runner()
        self.estop.reset()
        try:
            runner = Runner(recipe_path, self.cell_path, self.seed, self.estimator,
                            self.log_dir, estop=self.estop)  # fmt: skip
        except Exception as exc:  # the reader sees which device kept the cell from opening
            report = {"ok": False, "open": down(str(exc))}
            self._set_devices([_role_status("cell", self.cell_name, report)])
            raise
        runner.observers.append(self._cycle_entered)
        self.runner = runner
        self._probe()

    def _close_runner(self) -> None:
        runner, self.runner = self.runner, None
        if runner is not None:
            runner.close()

    def _cycle_entered(self, _cycle, state: str) -> None:
        self.cycle_state = state
        for observer in list(self.cycle_observers):
            observer(self._cycle_index, state)
        self._changed("cycle")

    def _execute_part(self) -> None:
        job, runner = self.job, self.runner
        assert job is not None and runner is not None, "Execute without a job or an open cell"
        if self._job_abort is not None or job.remaining == 0:
            if self._job_abort is not None:
                self.job = self.store.set_job_state(job.id, "aborted", self._job_abort)
            self.machine.state_complete(State.EXECUTE)
            return
        if self._disk_is_low():
            return
        cycle = self._cycle_index = job.done  # the seed index: a job replays `cell run`
        run_id = runner.new_run_id(cycle)
        self.store.begin_part(job, run_id, self.machine.mode.name.title())
        try:
            result = runner.run_cycle(cycle, run_id)
        except BaseException:
            self.store.interrupt_part(run_id)  # no finished log: the part is redone
            raise
        self.store.finish_part(run_id, result.as_json())
        self._keep_last_part(runner.last_record)
        self.job = self.store.job(job.id)
        self.cycle_state = ""
        self._changed()
        device_fault = result.failure_kind in (FailureKind.DEVICE, FailureKind.DEVICE_TIMEOUT)
        if device_fault or time.monotonic() - self._probed_at >= HEALTH_PERIOD_S:
            self._probe()  # after a device fault: which one, before Aborting closes the cell
        if result.outcome != "success" and not _part_failure(result):
            self._fault(result.cause)
        if self.retention is not None:
            prune(self.log_dir, self.retention)

    def _keep_last_part(self, record) -> None:
        insertion = getattr(record, "insertion", None)
        if insertion is not None:
            samples = [(w.depth_mm, abs(w.fz)) for w in insertion.trace if w.depth_mm is not None]
            step = max(1, len(samples) // 200)
            self.last_wrench = {
                "depth_mm": [round(d, 4) for d, _ in samples[::step]],
                "fz_n": [round(f, 3) for _, f in samples[::step]],
                "insertion_force_n": self.runner.recipe.process.insertion_force_n,
                "force_limit_n": self.runner.recipe.process.force_limit_n,
            }
        if getattr(record, "estimate", None) is not None:
            self.last_overlay = hole_image_overlay(record, self.runner.recipe)
        frames = {k: getattr(record, k, None) for k in ("peg", "hole")}
        images = {k: f.image for k, f in frames.items() if f is not None}
        if images:
            self._images = images
            self._image_version += 1

    def image_versions(self) -> dict[str, int]:
        """Which tactile images there are, with a number that changes with each part."""
        return {k: self._image_version for k in self._images}

    def last_image_png(self, kind: str) -> bytes | None:
        """The last part's ``peg`` or ``hole`` tactile image as PNG, or None."""
        image = self._images.get(kind)
        if image is None:
            return None
        import cv2

        ok, png = cv2.imencode(".png", image[..., ::-1])
        return png.tobytes() if ok else None

    def _disk_is_low(self) -> bool:
        """Hold before a part whose log might not fit: the log folder's disk has less free
        than ``min_free_mb``. Unhold tries again (and holds again while it is still low)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        free_mb = self._free_bytes(self.log_dir) / 1e6
        if free_mb >= self.min_free_mb:
            return False
        self.stop_reason = (
            f"low disk: {free_mb:.0f} MB free for {self.log_dir}, below the "
            f"{self.min_free_mb:.0f} MB kept free; free space (`cell logs prune`), then Unhold"
        )
        log.warning("hold: %s", self.stop_reason)
        try:
            self.machine.command(Command.HOLD)
        except CommandRefused:
            pass  # a Stop or Abort overtook it
        return True

    def _completing(self) -> None:
        if self.job is not None and self.job.state == "running":
            self.job = self.store.set_job_state(self.job.id, "ended")

    def _aborting(self) -> None:
        self._close_runner()

    def _reconcile(self) -> tuple[int, int]:
        """Settle the parts a crash left running, from the log index (module doc)."""
        try:
            entries = logindex.read(self.log_dir)
        except CellError:
            entries = []
        return self.store.reconcile({e["run_id"]: e for e in entries})


def _role_status(role: str, plugin: str, report: dict[str, Any]) -> dict[str, Any]:
    """One role's health for readers: ``{"role", "plugin", "ok", "devices": [{"name", "ok",
    "detail"}]}``, from a plugin's health report (its text values; a value marked down is a
    device that is down, with its reason)."""
    downed = down_devices(report)
    lines = [
        {"name": k, "ok": k not in downed, "detail": downed.get(k, v)}
        for k, v in report.items()
        if k != "ok" and isinstance(v, str)
    ]
    ok = bool(report.get("ok", True))
    if not ok and not downed:
        lines.append({"name": role, "ok": False, "detail": "reports a fault, naming no device"})
    return {"role": role, "plugin": plugin, "ok": ok, "devices": lines}


def _part_failure(result: CycleResult) -> bool:
    """A failed part the process caused (the machine is fine), not a fault of the machine."""
    return result.failure_kind in PART_FAILURES
