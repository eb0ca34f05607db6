"""Wires a cell config and a recipe into runs of cycles; run ids; outcomes.

A run is ``cycles`` insertion attempts with one seed. In simulation each cycle perturbs the
true hole like the paper's real-robot protocol (Δx, Δy ~ U(−4, 4) mm, Δθ ~ U(0, 360)°), seeded
by ``(seed, cycle)``, so a run is reproducible cycle by cycle.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from cell import __version__, registry
from cell.contracts import PluginContext
from cell.environment import Environment, open_environment
from cell.estop import EStop
from cell.failures import count_causes, first_of_each
from cell.geometry import pose_error
from cell.locate import locate
from cell.logs import index as logindex
from cell.logs.summary import summary_of_cycle
from cell.recipe import (
    CellConfig,
    ConnectorRecipe,
    check_cell_for_recipe,
    load_cell,
    load_recipe,
)
from cell.sequence import Cycle, Plugins
from cell.world import SimWorld


@dataclass
class CycleResult:
    """One cycle's summary line (what ``cell run`` prints)."""

    cycle: int
    outcome: str
    cause: str
    failed_state: str
    estimate: dict[str, float] | None
    truth: dict[str, float] | None
    error: dict[str, float] | None
    cycle_s: float
    sim_s: float | None
    estimate_s: float | None
    retouches: int
    log: str
    estimator: str
    oracle: bool
    #: the failure's kind (:class:`cell.failures.FailureKind` value); "" for a success
    failure_kind: str = ""

    @property
    def estimate_refused(self) -> bool:
        """Whether the cycle failed at the estimate: its error (if the truth is known) is that
        of an estimate the cell refused and never acted on."""
        return self.outcome != "success" and self.failed_state == "estimate"

    def as_json(self) -> dict[str, Any]:
        return {
            "cycle": self.cycle,
            "outcome": self.outcome,
            "cause": self.cause,
            "failed_state": self.failed_state,
            "estimate": self.estimate,
            "truth": self.truth,
            "error": self.error,
            "cycle_s": round(self.cycle_s, 4),
            "sim_s": self.sim_s,
            "estimate_s": self.estimate_s,
            "retouches": self.retouches,
            "log": self.log,
            "estimator": self.estimator,
            "oracle": self.oracle,
            "failure_kind": self.failure_kind,
        }


def _flat_estimate(est) -> dict[str, Any]:
    """An estimate as a cycle's summary gives it: its logged form with the pose flattened
    (``x_mm``, ``y_mm``, ``theta_deg`` beside the confidence); its wall time is the result's
    ``estimate_s``, so the summary of a seeded cycle is the same on every run."""
    logged = est.as_dict()
    logged.pop("elapsed_s")
    return {**logged.pop("T_sp_sh"), **logged}


def _plugin_label(role: str, name: str) -> str:
    return f"{name} ({registry.version_of(role, name)})"


class Runner:
    """Runs cycles of one recipe on one cell."""

    def __init__(
        self,
        recipe_path: str | Path,
        cell_path: str | Path,
        seed: int = 0,
        estimator: str | None = None,
        log_dir: str | Path = "logs",
        estop: EStop | None = None,
        live: tuple[str, int] | None = None,
    ):
        self.live = live  # (host, port) of a Foxglove live view, or None
        self.recipe_path, self.cell_path = resolve_recipe(recipe_path), resolve_cell(cell_path)
        self.recipe: ConnectorRecipe = load_recipe(self.recipe_path)
        self.cell: CellConfig = load_cell(self.cell_path)
        check_cell_for_recipe(self.cell, self.cell_path, self.recipe, self.recipe_path)
        if estimator:
            self.cell = self.cell.model_copy(
                update={
                    "estimator": self.cell.estimator.model_copy(
                        update={
                            "plugin": estimator,
                            "params": {}
                            if estimator != self.cell.estimator.plugin
                            else self.cell.estimator.params,
                        }
                    )
                }
            )
        self.seed = seed
        self.log_dir = Path(log_dir)
        self.estop = estop if estop is not None else EStop()
        self.declared_cell = self.cell
        self.last_record = None  # the last cycle's CycleRecord (states, frames, insertion)
        #: callables ``(cycle, state)`` told of every state a cycle enters (fault drivers,
        #: status displays); they run on the cycle's thread, after the state is logged
        self.observers: list = []
        self.plugins: list = []
        #: what the plugins act in: nothing (real), the simulated world, or loopback simulators
        self.environment = open_environment(self.recipe, self.cell, seed)
        self.world: SimWorld | None = self.environment.context_world
        if self.world is not None:
            world = self.world
            self.estop.sim_clock = lambda: world.clock_s
        self.context = PluginContext(self.recipe, seed, self.world, self.estop)
        try:
            self.cell = self.environment.wired(self.cell)
            self.sensor = registry.build("sensor", self.cell.sensor, self.context)
            self.plugins.append(self.sensor)
            self.robot = registry.build("robot", self.cell.robot, self.context)
            self.plugins.append(self.robot)
            self.estimator = registry.build("estimator", self.cell.estimator, self.context)
            self.plugins.append(self.estimator)
            for plugin in self.plugins:
                plugin.connect()
            t0 = time.perf_counter()
            for plugin in self.plugins:
                plugin.warm_up()
            #: wall-clock s the plugins' one-time warm-up took (before the first cycle)
            self.warm_up_s = time.perf_counter() - t0
        except BaseException:
            self.close()
            raise

    def metadata(self, cycle: int, run_id: str) -> dict[str, str]:
        c = self.cell
        return {
            "run_id": run_id,
            "cycle": str(cycle),
            "software": f"touch2insert {__version__}",
            "recipe": self.recipe.name,
            "recipe_hash": self.recipe.content_hash(),
            "cell": c.name,
            "cell_hash": self.declared_cell.content_hash(),
            "seed": str(self.seed),
            # which clock the cycle's stamps (states, wrench, estimate) are on
            "clock": "simulated" if self.world is not None else "wall",
            "warm_up_s": f"{self.warm_up_s:.2f}",
            **{
                f"plugin.{role}": _plugin_label(role, getattr(c, role).plugin)
                for role in ("sensor", "robot", "estimator", "logger")
            },
            "oracle_estimator": str(bool(getattr(self.estimator, "is_oracle", False))).lower(),
        }

    def new_run_id(self, cycle: int) -> str:
        """A unique run id: recipe, UTC start, seed, cycle and a random suffix."""
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        return f"{self.recipe.name}-{stamp}-s{self.seed}-c{cycle:03d}-{uuid.uuid4().hex[:6]}"

    def run_cycle(self, cycle: int, run_id: str | None = None) -> CycleResult:
        """Run one cycle, log it, and summarise it; ``run_id`` names it (default: a new one,
        :meth:`new_run_id`), so a caller can record which log a cycle will write first."""
        self.environment.new_cycle(cycle)
        run_id = run_id or self.new_run_id(cycle)
        extra: dict[str, Any] = {"log_dir": str(self.log_dir), "start_ns": time.time_ns()}
        if self.live is not None:
            extra.update(live_host=self.live[0], live_port=self.live[1])
        logger = registry.build("logger", self.cell.logger, self.context, extra)
        attachments = {
            "recipe.yaml": self.recipe_path.read_bytes(),
            "cell.yaml": self.cell_path.read_bytes(),
        }
        t0 = time.perf_counter()
        started = datetime.now(UTC)
        path = logger.open_cycle(run_id, self.metadata(cycle, run_id), attachments)
        try:
            record = Cycle(
                self.recipe,
                self.cell,
                Plugins(self.sensor, self.robot, self.estimator, logger),
                self.world,
                self.estop,
                tuple(self.observers),
            ).run()
        finally:
            logger.close_cycle()
        self.last_record = record
        elapsed = time.perf_counter() - t0
        est = record.estimate
        truth, error = self._truth_and_error(record)
        summary = summary_of_cycle(
            cell=self.cell.name, seed=self.seed, cycle=cycle, estimator=self.cell.estimator.plugin,
            software=f"touch2insert {__version__}", record=record, error=error, cycle_s=elapsed,
        )  # fmt: skip
        self._index(Path(path), run_id, started, record, summary)
        return CycleResult(
            cycle,
            record.outcome,
            record.cause,
            record.failed_state,
            None if est is None else _flat_estimate(est),
            truth,
            error,
            elapsed,
            None if self.world is None else self.world.clock_s,
            record.estimate_wall_s if est is not None else None,
            record.retouches,
            path,
            self.cell.estimator.plugin,
            bool(getattr(self.estimator, "is_oracle", False)),
            str(record.failure_kind or ""),
        )

    def _truth_and_error(self, record) -> tuple[dict | None, dict[str, float] | None]:
        """SIMULATION TRUTH of a cycle (the rendered frames', else what the environment keeps,
        as a loopback's tactile feed), and the estimate's error against it; None, None on a
        real cell."""
        peg, hole = record.peg, record.hole
        if peg is not None and hole is not None and peg.truth and hole.truth:
            T_true = hole.truth.T_s_part @ peg.truth.T_s_part.inverse()
        else:
            T_true = self.environment.true_T_sp_sh()
        if T_true is None:
            return None, None
        if record.estimate is None:
            return T_true.as_dict(), None
        et, er = pose_error(record.estimate.T_sp_sh, T_true, self.recipe.symmetry)
        return T_true.as_dict(), {"trans_mm": et, "rot_deg": er}

    def _index(self, path: Path, run_id: str, started: datetime, record,
               summary: dict[str, Any]) -> None:  # fmt: skip
        """Append the finished log, with its summary, to the folder's tamper-evident index."""
        if not path.exists():
            return
        entry = logindex.entry_of_file(
            path,
            run_id=run_id,
            start=started.isoformat(),
            end=datetime.now(UTC).isoformat(),
            recipe=self.recipe.name,
            recipe_hash=self.recipe.content_hash(),
            outcome=record.outcome,
            cause=record.cause,
            summary=summary,
        )
        logindex.append(path.parent, entry)

    def run(self, cycles: int) -> Iterator[CycleResult]:
        """Run up to ``cycles`` cycles; none starts once a stop was requested."""
        for i in range(cycles):
            if self.estop.requested:
                return
            yield self.run_cycle(i)

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close every plugin, then the environment; safe to call twice."""
        for plugin in getattr(self, "plugins", []):
            try:
                plugin.close()
            except Exception:  # closing must not mask the run's result
                pass
        environment = getattr(self, "environment", None)
        if environment is not None:
            environment.close()
            self.environment = Environment()  # closed: a second close does nothing


def resolve_recipe(name_or_path: str | Path) -> Path:
    """A recipe path, or a connector name (``cell.locate``: the user's folder, then shipped)."""
    return locate(name_or_path, "connectors")


def resolve_cell(name_or_path: str | Path) -> Path:
    """A cell-config path, or a cell name (``cell.locate``: the user's folder, then shipped)."""
    return locate(name_or_path, "cells")


def summarize(results: list[CycleResult]) -> dict[str, Any]:
    n = len(results)
    ok = sum(r.outcome == "success" for r in results)
    errs = [r.error for r in results if r.error and not r.estimate_refused]  # acted on
    est_t = [r.estimate_s for r in results if r.estimate_s is not None]
    failed = [r.cause for r in results if r.outcome != "success"]
    causes = count_causes(failed)
    return {
        "cycles": n,
        "success": ok,
        "success_rate": ok / n if n else 0.0,
        "mean_trans_mm": float(np.mean([e["trans_mm"] for e in errs])) if errs else None,
        "max_trans_mm": float(np.max([e["trans_mm"] for e in errs])) if errs else None,
        "mean_rot_deg": float(np.mean([e["rot_deg"] for e in errs])) if errs else None,
        "max_rot_deg": float(np.max([e["rot_deg"] for e in errs])) if errs else None,
        "refused_estimates": sum(r.estimate_refused for r in results),
        "median_estimate_s": float(np.median(est_t)) if est_t else None,
        "median_cycle_s": float(np.median([r.cycle_s for r in results])) if results else None,
        "failure_causes": causes,
        "failure_examples": first_of_each(failed),
    }
