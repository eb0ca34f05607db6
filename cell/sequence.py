"""The cycle's state machine (``transitions``): one insertion attempt.

    idle → grasp_from_jig → approach → touch → estimate → pre_insert → stiffness_insert → done
                                         ↑________│ (re-touch: doubtful, or opening cut by view)
    any working state ── fault / e-stop / timeout / force limit ──► safe ──► aborted

``grasp_from_jig`` also touches the peg tip while it sits in the jig (the peg frame), then
grasps it; ``touch`` presses the hole face at the vision-given nominal pose, shifted by
``retouch_offset_mm`` on every re-touch, or centred on the estimated hole when the opening
ran out of the view, turned so that a long opening lies along the view's long side; a part
whose rotation rests on one small feature confirms its first trusted estimate with a touch
turned 180° and inserts on the mean of the two (:mod:`cell.touch_policy` decides which).
``safe`` stops, retracts to the safe height and
releases. Every transition is logged before the next state's work begins.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Any

from transitions import Machine

from cell.contracts import (
    Estimate,
    InsertionResult,
    RunLogger,
    TactileFrame,
    down,
    down_devices,
)
from cell.errors import (
    CellError,
    CycleTimeout,
    DeviceError,
    EmergencyStop,
    EstimationError,
    ForceLimitError,
    InsertionFailed,
)
from cell.estop import EStop
from cell.failures import Failure, FailureKind
from cell.geometry import SE2, ee_target
from cell.logs import topics
from cell.recipe import CellConfig, ConnectorRecipe
from cell.touch_policy import TouchState, half_view_mm, next_step, search_pose

#: ``TOUCH2INSERT_TRACE_STATES=1`` prints every state entered to stderr, once it is logged.
TRACE_STATES = os.environ.get("TOUCH2INSERT_TRACE_STATES") == "1"

WORK_STATES = ["grasp_from_jig", "approach", "touch", "estimate", "pre_insert", "stiffness_insert"]
STATES = ["idle", *WORK_STATES, "done", "safe", "aborted"]
TRANSITIONS = [
    {"trigger": "start", "source": "idle", "dest": "grasp_from_jig"},
    {"trigger": "grasped", "source": "grasp_from_jig", "dest": "approach"},
    {"trigger": "arrived", "source": "approach", "dest": "touch"},
    {"trigger": "touched", "source": "touch", "dest": "estimate"},
    {"trigger": "confident", "source": "estimate", "dest": "pre_insert"},
    {"trigger": "retouch", "source": "estimate", "dest": "touch"},
    {"trigger": "positioned", "source": "pre_insert", "dest": "stiffness_insert"},
    {"trigger": "inserted", "source": "stiffness_insert", "dest": "done"},
    {"trigger": "fault", "source": ["idle", *WORK_STATES], "dest": "safe"},
    {"trigger": "secured", "source": "safe", "dest": "aborted"},
]


def mermaid_diagram() -> str:
    """The state diagram in mermaid syntax (what the README shows)."""
    lines = ["stateDiagram-v2", "    [*] --> idle"]
    for t in TRANSITIONS:
        sources = t["source"] if isinstance(t["source"], list) else [t["source"]]
        for s in sources:
            lines.append(f"    {s} --> {t['dest']}: {t['trigger']}")
    lines += ["    done --> [*]", "    aborted --> [*]"]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class _Detected:
    """When the cycle caught a failure: wall (monotonic), thread CPU and simulated s."""

    wall_s: float
    cpu_s: float
    sim_s: float | None


@dataclass(frozen=True)
class _Stopped(_Detected):
    """When the robot's stop returned, on the same clocks, and its error if it failed."""

    error: str = ""


@dataclass
class Plugins:
    """The four plugin instances a cycle runs with."""

    sensor: Any
    robot: Any
    estimator: Any
    logger: RunLogger


@dataclass
class CycleRecord:
    """What a cycle produced; filled in as it runs."""

    outcome: str = "running"
    cause: str = ""
    failed_state: str = ""
    peg: TactileFrame | None = None
    hole: TactileFrame | None = None
    background: TactileFrame | None = None
    estimate: Estimate | None = None
    insertion: InsertionResult | None = None
    retouches: int = 0
    estimate_wall_s: float = 0.0
    failure_kind: str = ""  # a FailureKind once failed
    failure: Failure | None = None
    #: the peg in the peg-touch sensor frame as measured (mm, deg), once estimated
    T_sp_p: SE2 | None = None
    #: where the cycle stands in its touches of the hole (:mod:`cell.touch_policy`)
    touches: TouchState = TouchState()
    #: where the next touch presses (world), once an estimate asked for one; None: nothing of
    #: the hole was seen, the search pattern about the nominal hole
    next_touch: SE2 | None = None


class Cycle:
    """One insertion attempt driven by the state machine; the model of ``transitions``."""

    def __init__(
        self,
        recipe: ConnectorRecipe,
        cell: CellConfig,
        plugins: Plugins,
        world: Any = None,
        estop: EStop | None = None,
        observers: tuple = (),
    ):
        self.recipe, self.cell, self.p, self.world = recipe, cell, plugins, world
        self.frames = cell.frames
        self.record = CycleRecord()
        self.estop = estop if estop is not None else EStop()
        #: callables ``(cycle, state)`` told of every state entered, once it is logged
        self.observers = tuple(observers)
        self._t0 = time.perf_counter()
        self.machine = Machine(
            model=self,
            states=STATES,
            transitions=TRANSITIONS,
            initial="idle",
            auto_transitions=False,
            after_state_change="_log_transition",
            send_event=True,
        )

    # ------------------------------------------------------------------ clock & logging
    def now(self) -> float:
        """Cycle time (s): simulated time in simulation, wall time otherwise."""
        return self.world.clock_s if self.world is not None else time.perf_counter() - self._t0

    def _log_transition(self, event) -> None:
        source = event.transition.source
        self.p.logger.state(self.now(), source, self.state, event.event.name)
        if TRACE_STATES:  # after the transition is durable in the log (crash tests read this)
            print(f"state: {self.state}", file=sys.stderr, flush=True)
        for observe in self.observers:
            observe(self, self.state)

    def _log_pose(self) -> None:
        pose, z = self.p.robot.pose()
        self.p.logger.pose(self.now(), "world", "ee", pose, z)

    # ------------------------------------------------------------------------ actions
    def _check_devices(self) -> None:
        """Every plugin's health before the cycle moves anything; a device that is down ends
        the cycle here, named, instead of hanging on its first call."""
        for role in ("sensor", "robot", "estimator"):
            report = getattr(self.p, role).health()
            if not report.get("ok", True):
                named = "; ".join(f"{k}: {down(why)}" for k, why in down_devices(report).items())
                raise DeviceError(f"{role} down before the cycle: {named or report}")

    def _grasp_from_jig(self) -> None:
        self._check_devices()
        f, safe_z = self.frames, self.frames.safe_height_mm
        if self.p.robot.pose()[1] < safe_z:  # never leave the last station sideways
            self._retract()
        jig = f.T_w_jig.to_se2()
        sensor_over_jig = jig @ f.T_ee_sensor.to_se2().inverse()
        self.p.robot.move_to(sensor_over_jig, safe_z)
        self.record.background = self.p.sensor.background()
        self.p.logger.frame(self.now(), self.record.background)
        self.p.estimator.prepare(self.record.background)  # runs on while the robot moves
        self.p.robot.move_to(sensor_over_jig, 0.0)
        self._T_w_sp = self.p.robot.pose()[0] @ f.T_ee_sensor.to_se2()
        self.record.peg = self.p.sensor.capture("peg")
        self.p.logger.frame(self.now(), self.record.peg)
        self.p.robot.move_to(sensor_over_jig, safe_z)
        cleared = self.p.robot.ready_gripper()  # at the safe height: the fingers are free
        if cleared:
            self.p.logger.event(self.now(), "warning", cleared)
        grip = jig @ f.T_p_ee.to_se2()
        self.p.robot.move_to(grip, 0.0)
        if not self.p.robot.grasp():
            raise CellError("grasp_from_jig: gripper closed on nothing (no peg in the jig?)")
        self.p.robot.move_to(grip, safe_z)
        self._log_pose()

    def _approach(self) -> None:
        f = self.frames
        over = f.T_w_hole_nominal.to_se2() @ f.T_ee_sensor.to_se2().inverse()
        self.p.robot.move_to(over, self.recipe.process.approach_height_mm)
        self._log_pose()

    def _touch(self) -> None:
        f, proc = self.frames, self.recipe.process
        r = self.record
        if r.next_touch is not None:
            sensor_pose = r.next_touch
        elif r.retouches:  # nothing of the hole seen: the search pattern
            sensor_pose = f.T_w_hole_nominal.to_se2() @ search_pose(r.retouches, proc)
        else:
            sensor_pose = f.T_w_hole_nominal.to_se2()
        over = sensor_pose @ f.T_ee_sensor.to_se2().inverse()
        self.p.robot.move_to(over, proc.approach_height_mm)
        self.p.robot.move_to(over, 0.0)
        self._T_w_sh = self.p.robot.pose()[0] @ f.T_ee_sensor.to_se2()
        self.record.hole = self.p.sensor.capture("hole")
        self.p.logger.frame(self.now(), self.record.hole)
        self.p.robot.move_to(over, proc.approach_height_mm)
        self._log_pose()

    def _estimate(self) -> str:
        t0 = time.perf_counter()
        r = self.record
        est = self.p.estimator.estimate(r.peg, r.hole, r.background)
        r.estimate_wall_s = time.perf_counter() - t0
        if self.world is not None:  # the estimate's compute time is real time of the cycle
            self.world.advance(r.estimate_wall_s)
        r.estimate = est
        self.p.logger.estimate(
            self.now(), est, oracle=getattr(self.p.estimator, "is_oracle", False)
        )
        self._log_frames_and_truth()
        step = next_step(est, self._T_w_sh, self.recipe, half_view_mm(r.hole), r.touches)
        r.touches, r.retouches = step.state, step.state.retouches
        if step.action == "refuse":
            raise EstimationError(f"estimate: {step.note}")
        if step.note:
            self.p.logger.event(self.now(), step.level, f"estimate: {step.note}")
        if step.action in ("retouch", "reverse"):
            r.next_touch = None if step.touch_at is None else self._T_w_sh @ step.touch_at
            return "retouch"
        if step.estimate is not est:  # the reversal's mean of two touches
            r.estimate = step.estimate
            self.p.logger.estimate(
                self.now(), r.estimate, oracle=getattr(self.p.estimator, "is_oracle", False)
            )
        return "confident"

    def _measured_frames(self) -> tuple[SE2, SE2]:
        """``T_sp_p`` (peg in the peg-touch sensor frame) and ``T_p_ee`` (from the jig)."""
        f = self.frames
        return self._T_w_sp.inverse() @ f.T_w_jig.to_se2(), f.T_p_ee.to_se2()

    def _log_frames_and_truth(self) -> None:
        """The measured frames the estimate is composed with, and (simulation only) the truth."""
        T_sp_p, T_p_ee = self._measured_frames()
        self.record.T_sp_p = T_sp_p
        self.p.logger.data(
            self.now(),
            topics.FRAMES,
            {
                "T_w_sh": self._T_w_sh.as_dict(),
                "T_sp_p": T_sp_p.as_dict(),
                "T_p_ee": T_p_ee.as_dict(),
            },
        )
        r = self.record
        if self.world is not None and r.peg.truth is not None and r.hole.truth is not None:
            true_map = r.hole.truth.T_s_part @ r.peg.truth.T_s_part.inverse()
            self.p.logger.data(
                self.now(),
                topics.SIM_TRUTH,
                {  # SIMULATION GROUND TRUTH
                    "T_w_hole": self.world.T_w_hole.as_dict(),
                    "T_ee_p": (self.world.peg_in_gripper or SE2()).as_dict(),
                    "T_sp_sh_true": true_map.as_dict(),
                },
            )

    def _pre_insert(self) -> None:
        T_sp_p, T_p_ee = self._measured_frames()
        T_w_h, T_w_ee = ee_target(self._T_w_sh, self.record.estimate.T_sp_sh, T_sp_p, T_p_ee)
        self.p.robot.move_to(T_w_ee, self.recipe.process.approach_height_mm)
        self.p.robot.move_to(T_w_ee, 0.5)
        self.p.logger.pose(self.now(), "world", "hole_estimate", T_w_h, 0.0)
        self._log_pose()

    def _stiffness_insert(self) -> None:
        result = self.p.robot.stiffness_insert(self.recipe)
        self.record.insertion = result
        for w in result.trace:
            self.p.logger.wrench(w)
        limit = self.recipe.process.force_limit_n
        if result.stopped_by_estop:
            req = self.estop.requests[-1] if self.estop.requests else None
            raise EmergencyStop(f"stiffness_insert: {result.cause}", request=req)
        if not result.success:
            over = (
                f", Fz {result.max_force_n:.1f} N > limit {limit:.1f} N"
                if result.max_force_n > limit and not result.at_force_limit
                else ""
            )
            error = ForceLimitError if (over or result.at_force_limit) else InsertionFailed
            raise error(
                f"stiffness_insert: {result.cause}{over} (depth reached "
                f"{result.depth_reached_mm:.2f} mm)"
            )
        if result.max_force_n > limit:
            raise ForceLimitError(
                f"stiffness_insert: force limit breached, Fz {result.max_force_n:.1f} N > "
                f"{limit:.0f} N"
            )
        self.p.robot.release()  # leave the part in the hole
        self._retract()
        self._log_pose()

    def _stop_now(self) -> _Stopped:
        """The safe state's first act, before anything is logged: stop the robot. Returns
        when it stopped on each clock (wall, thread CPU, simulated). Every stop request so far
        is taken over: only a new one interrupts the retract."""
        self.estop.begin_safe()
        try:
            self.p.robot.stop()
            error = ""
        except Exception as exc:  # the safe state must not raise
            error = str(exc)
        return _Stopped(
            time.monotonic(),
            time.thread_time(),
            self.now() if self.world is not None else None,
            error,
        )

    def _safe(self, kind: FailureKind, detail: str, detected: _Detected, stopped: _Stopped) -> None:
        """Retract and release after :meth:`_stop_now`; each step is tried even if an earlier
        one fails. The time from detection (an e-stop: its request) to the robot's stop is
        logged on ``/cell/safe``: wall clock, the cycle thread's CPU time (the cell's own
        work, whatever else the machine runs) and, in simulation, the simulated clock. A new
        e-stop request during the retract forces the stop: the arm holds where it is and the
        part stays in the gripper."""
        if stopped.error:
            self.p.logger.event(self.now(), "error", f"safe: stop failed: {stopped.error}")
        estop_kind = kind.is_stop
        period_s = float(getattr(self.p.robot, "control_period_s", 0.0) or 0.0)
        if estop_kind and self.estop.first is not None:
            lat = self.estop.latency(stopped.wall_s, stopped.sim_s)
            source = self.estop.requests[-1].source
        else:
            lat = {"wall_s": stopped.wall_s - detected.wall_s}
            if detected.sim_s is not None and stopped.sim_s is not None:
                lat["sim_s"] = stopped.sim_s - detected.sim_s
            source = "cycle"
        forced = False
        for label, action in (("retract", self._retract), ("release", self.p.robot.release)):
            if forced:
                break
            try:
                action()
            except EmergencyStop as exc:  # a second request: hold here, keep the part
                forced = True
                self.p.logger.event(
                    self.now(), "error", f"safe: {label} interrupted, stop forced: {exc}"
                )
            except Exception as exc:  # the safe state must not raise
                self.p.logger.event(self.now(), "error", f"safe: {label} failed: {exc}")
        record = {
            "kind": kind,
            "state": self.record.failed_state,
            "source": source,
            "detail": detail,
            "stop_latency_wall_ms": 1000.0 * lat["wall_s"],
            "stop_latency_cpu_ms": 1000.0 * (stopped.cpu_s - detected.cpu_s),
            "control_period_ms": 1000.0 * period_s,
            "forced": forced,
        }
        if "sim_s" in lat:
            record["stop_latency_sim_ms"] = 1000.0 * lat["sim_s"]
        self.p.logger.data(self.now(), topics.SAFE, record)

    def _retract(self) -> None:
        """Straight up to the safe height, where the end effector is."""
        pose, _ = self.p.robot.pose()
        self.p.robot.move_to(pose, self.frames.safe_height_mm)

    # ---------------------------------------------------------------------------- run
    def run(self) -> CycleRecord:
        """Run the cycle to ``done`` or ``aborted``; never raises for plugin failures."""
        steps = {
            "grasp_from_jig": (self._grasp_from_jig, "grasped"),
            "approach": (self._approach, "arrived"),
            "touch": (self._touch, "touched"),
            "estimate": (self._estimate, None),
            "pre_insert": (self._pre_insert, "positioned"),
            "stiffness_insert": (self._stiffness_insert, "inserted"),
        }
        try:
            self.start()
            while self.state in steps:
                self.estop.check(self.state)
                action, trigger = steps[self.state]
                wall0, sim0 = time.perf_counter(), self.now()
                result = action()
                self.estop.check(self.state)  # a request that came while nothing moved
                wall, sim = time.perf_counter() - wall0, self.now() - sim0
                if max(wall, sim) > self.cell.state_timeout_s:
                    clocks = f"{wall:.1f} s wall-clock" + (
                        f", {sim:.1f} s simulated" if self.world is not None else ""
                    )
                    raise CycleTimeout(
                        f"{self.state}: took {clocks} > timeout {self.cell.state_timeout_s:.1f} s"
                    )
                self.trigger(trigger or result)
        except Exception as exc:  # every failure ends in the safe state, cause logged
            detected = _Detected(
                time.monotonic(), time.thread_time(), self.now() if self.world else None
            )
            self._enter_safe(exc, detected, self._stop_now())
            return self.record
        if self.estop.pending:  # after the part was inserted and the arm retracted
            req = self.estop.requests[-1]
            self.p.logger.event(
                self.now(),
                "warning",
                f"stop requested ({req.source}: {req.reason}) after the part was inserted; "
                "the arm is at the safe height",
            )
        self.record.outcome = "success"
        self.record.cause = "inserted"
        self.p.logger.outcome(
            self.now(), {"outcome": "success", "cause": "inserted", "final_state": self.state}
        )
        return self.record

    def _enter_safe(self, exc: Exception, detected: _Detected, stopped: _Stopped) -> None:
        r = self.record
        failure = Failure.from_exception(self.state, exc)
        r.failure = failure
        r.failed_state, r.failure_kind, r.cause = failure.state, failure.kind, failure.cause
        cause = failure.cause
        self.p.logger.event(self.now(), "error", cause)
        if self.state in ("idle", *WORK_STATES):
            self.fault()
        self._safe(r.failure_kind, cause, detected, stopped)
        self.secured()
        r.outcome = "failed"
        self.p.logger.outcome(
            self.now(),
            {"outcome": "failed", "final_state": self.state, **failure.as_dict()},
        )
