"""The real cell's arm (``melfa``): MELFA RV-4FRL over MXT, a Robotiq 2F gripper, a wrist F/T.

Frames and units. The cell frame ``w`` is the robot base frame. At this plugin's boundary
poses are planar (x, y mm; θ degrees about z) plus the height ``z`` (mm) above the work
surface; on the wire the tool points down (A = 180°, B = 0°), C = θ + ``c_offset_deg``, and
robot z = z + ``surface_z_mm``. Forces are N, torques N·mm; Fz > 0 resists the insertion.

Motion: :meth:`move_to` streams one interpolated MOVE per controller cycle at ``speed_mm_s``
until the reported pose is within ``position_tolerance_mm`` (or ``move_timeout_s``). While
a part is held the gripper is polled every ``gripper_poll_s`` (the 2F faults without traffic
for 1 s; a lost part raises :class:`GraspLostError`).

Insertion is an admittance loop at the controller's cycle on the wrist wrench:
``v_z = v · clip(1 − Fz / F_push, −1, 1)`` (F_push = ``push_fraction`` × the recipe's force
limit) and a lateral compliance ``x = x₀ + Fx / k`` (k: the recipe's lateral stiffness). It
succeeds at the recipe's stroke (hole chamfer + insertion depth), fails on the force limit,
on a stall, or on a timeout. Before it starts, at the pre-insert height with the peg in free
air, the wrist wrench is tared (``TARE_SAMPLES`` distinct frames averaged and subtracted from every
read of the loop: the sensor's drift and the peg's weight); a free-air Fz beyond
``TARE_LIMIT_SHARE`` of the force limit refuses the insertion instead.

Faults: every device call has a timeout; failures raise DeviceError / DeviceTimeoutError /
GraspLostError, which the state machine maps to the safe state. A device that failed is
marked down; the next cycle's first call on it reconnects once (serial, CAN) or reports it
down. Nothing reconnects silently during an insertion.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from cell.contracts import InsertionResult, PluginContext, Robot, Wrench, down
from cell.errors import DeviceError, DeviceTimeoutError, GraspLostError
from cell.geometry import SE2
from cell.params import FiniteNonNegative, FinitePositive, PluginParams, parse_params
from plugins.devices.ati_netcan import AtiNetCan
from plugins.devices.melfa_mxt import CYCLE_S, MelfaRealtime
from plugins.devices.robotiq_ft300 import RobotiqFT300
from plugins.devices.robotiq_gripper import RobotiqGripper

#: distinct wrist wrench frames averaged for the tare before each insertion
TARE_SAMPLES = 10
#: s the tare waits at most for them (an FT 300 streams at 100 Hz: 10 frames in 0.1 s)
TARE_WINDOW_S = 0.5
#: a free-air Fz beyond this share of the recipe's force limit is no tare (module doc)
TARE_LIMIT_SHARE = 0.5


def distinct_reads(
    read: Callable[[], Wrench], count: int, window_s: float, poll_s: float = 0.002
) -> list[Wrench]:
    """``count`` wrenches of distinct frames (by stamp) from ``read``, or those that arrived
    within ``window_s`` (at least one): a streaming sensor returns its newest frame, which
    back-to-back reads mostly repeat, so their mean would be one frame's noise."""
    frames: dict[float, Wrench] = {}
    deadline = time.monotonic() + window_s
    while True:
        w = read()
        frames[w.stamp_s] = w
        if len(frames) >= count or time.monotonic() >= deadline:
            return list(frames.values())
        time.sleep(poll_s)


def tared(w: Wrench, tare: Wrench) -> Wrench:
    """``w`` less ``tare`` on every axis (N, N·mm), at ``w``'s stamp."""
    return Wrench(w.stamp_s, w.fx - tare.fx, w.fy - tare.fy, w.fz - tare.fz,
                  w.tx - tare.tx, w.ty - tare.ty, w.tz - tare.tz)  # fmt: skip


class GripperParams(PluginParams):
    """The Robotiq 2F on RS-485 (115200 8N1)."""

    port: str  # the serial adapter, e.g. /dev/ttyUSB0
    slave: int = Field(9, ge=1, le=247)  # Modbus slave id
    timeout_s: FinitePositive = 0.1  # per reply
    speed: int = Field(255, ge=0, le=255)  # rSP
    force: int = Field(150, ge=0, le=255)  # rFR


class Ft300Params(PluginParams):
    """A Robotiq FT 300 streaming on RS-485 (19200 8N1)."""

    kind: Literal["ft300"]
    port: str
    stream_timeout_s: FinitePositive = 0.2


class AtiNetCanParams(PluginParams):
    """An ATI Net CAN OEM transducer on a CAN bus."""

    kind: Literal["ati_netcan"]
    channel: str  # e.g. can0
    interface: str = "socketcan"  # a python-can interface name
    base: int = Field(0, ge=0, le=0x7F)  # the transducer's base id (DIP switches)
    bitrate: int | None = Field(None, gt=0)
    timeout_s: FinitePositive = 0.05  # per reply


class InsertionParams(PluginParams):
    """The admittance insertion (see the module doc); its lateral stiffness is the recipe's
    ``process.lateral_stiffness_n_per_mm`` (one source per quantity)."""

    speed_mm_s: FinitePositive = 5.0
    push_fraction: Annotated[FinitePositive, Field(le=1.0)] = 0.8  # of the force limit
    stall_s: FinitePositive = 0.5  # no progress this long: stalled
    timeout_s: FinitePositive = 15.0
    depth_tolerance_mm: FiniteNonNegative = 0.05

    @model_validator(mode="before")
    @classmethod
    def _stiffness_is_the_recipes(cls, data: Any) -> Any:
        if isinstance(data, dict) and "lateral_stiffness_n_per_mm" in data:
            raise ValueError(
                "lateral_stiffness_n_per_mm is the recipe's (process.lateral_stiffness_n_per_mm)"
                ", not the cell's: remove it here"
            )
        return data


class MelfaParams(PluginParams):
    """The real cell's arm, gripper and wrist F/T (frames and units: the module doc)."""

    host: str  # the controller's address
    port: int = Field(10000, ge=1, le=65535)  # MXT on UDP
    controller: Literal[tuple(CYCLE_S)] = "CR800"  # type: ignore[valid-type]
    max_lost_packets: int = Field(100, ge=1)  # a run of lost replies this long: robot down
    surface_z_mm: float = 0.0  # robot z of the work surface (cell z = 0)
    c_offset_deg: float = Field(0.0, ge=-360.0, le=360.0)  # tool C when the cell's θ is 0
    speed_mm_s: FinitePositive = 250.0
    position_tolerance_mm: FinitePositive = 0.05
    move_timeout_s: FinitePositive = 20.0
    #: the 2F faults after 1 s without traffic: poll well inside it
    gripper_poll_s: Annotated[FinitePositive, Field(le=0.5)] = 0.2
    gripper: GripperParams
    ft_sensor: Ft300Params | AtiNetCanParams = Field(discriminator="kind")
    insertion: InsertionParams = InsertionParams()


def _ft_sensor(cfg: Ft300Params | AtiNetCanParams):
    """The wrist F/T client ``cfg`` names."""
    if isinstance(cfg, Ft300Params):
        return RobotiqFT300(cfg.port, cfg.stream_timeout_s)
    return AtiNetCan(
        cfg.channel,
        interface=cfg.interface,
        base=cfg.base,
        bitrate=cfg.bitrate,
        timeout_s=cfg.timeout_s,
    )


class MelfaCellRobot(Robot):
    """MELFA arm + Robotiq gripper + wrist F/T, as one robot plugin."""

    Params = MelfaParams

    def __init__(self, params: dict[str, Any], context: PluginContext):
        p = parse_params("melfa robot", MelfaParams, params)
        self.context = context
        self.controller = p.controller
        self.arm = MelfaRealtime(p.host, p.port, self.controller, max_lost=p.max_lost_packets)
        self.cycle_s = CYCLE_S[self.controller]
        self.control_period_s = self.cycle_s
        g = p.gripper
        self.gripper = RobotiqGripper(g.port, g.slave, g.timeout_s)
        self.grip_speed, self.grip_force = g.speed, g.force
        self.ft = _ft_sensor(p.ft_sensor)
        self.ft_kind = p.ft_sensor.kind
        self.surface_z_mm = p.surface_z_mm
        self.c_offset_deg = p.c_offset_deg
        self.speed_mm_s = p.speed_mm_s
        self.tolerance_mm = p.position_tolerance_mm
        self.move_timeout_s = p.move_timeout_s
        self.gripper_poll_s = p.gripper_poll_s
        ins = p.insertion
        self.ins_speed = ins.speed_mm_s
        self.push_fraction = ins.push_fraction
        self.stall_s = ins.stall_s
        self.ins_timeout_s = ins.timeout_s
        self.depth_tol = ins.depth_tolerance_mm
        self._pose: tuple[float, ...] | None = None  # robot x, y, z mm, a, b, c deg
        self._holding = False
        self._down: dict[str, str] = {}
        self._last_grip_poll = 0.0
        self._wrench = Wrench(0.0, 0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ lifecycle
    def _devices(self):
        return (("arm", self.arm), ("gripper", self.gripper), ("ft_sensor", self.ft))

    def connect(self) -> None:
        """Connect every device (each is tried); raise once, naming all that did not answer."""
        failed = []
        for name, _ in self._devices():
            try:
                self._connect_one(name)
            except DeviceError as exc:
                failed.append(str(exc))
        if failed:
            raise DeviceError("; ".join(failed))

    def _connect_one(self, name: str) -> None:
        try:
            if name == "arm":
                self._pose = self.arm.connect()
            elif name == "gripper":
                self.gripper.connect()  # activates it unless it is active and fault-free
                self.gripper.start_keepalive(self.gripper_poll_s)
            else:
                self.ft.connect()
        except DeviceError as exc:
            self._down[name] = str(exc)
            raise DeviceError(f"melfa {name} down: {exc}") from exc
        self._down.pop(name, None)

    def _call(self, name: str, fn, *args):
        """Call a device; a failure marks it down (and re-raises with the device named)."""
        if name in self._down:
            self._reconnect(name)
        try:
            return fn(*args)
        except GraspLostError:
            raise
        except DeviceTimeoutError as exc:
            self._down[name] = str(exc)
            raise DeviceTimeoutError(f"melfa {name}: {exc}") from exc
        except DeviceError as exc:
            self._down[name] = str(exc)
            raise DeviceError(f"melfa {name}: {exc}") from exc

    def _reconnect(self, name: str) -> None:
        """One reconnect attempt between operations; a device that stays silent is down."""
        device = dict(self._devices())[name]
        try:
            device.close()
        except Exception:  # closing a dead link may fail; the reconnect decides
            pass
        try:
            self._connect_one(name)
        except DeviceError as exc:
            before, now = self._down.get(name, ""), str(exc)
            same = not before or before in now or now in before
            earlier = "" if same else f"; before it: {before}"
            raise DeviceError(f"{now} (reconnect failed{earlier})") from exc

    def health(self) -> dict[str, Any]:
        report: dict[str, Any] = {"ok": True}
        for name, _ in self._devices():
            try:
                if name in self._down:
                    self._reconnect(name)
                if name == "arm":
                    self._pose = self._null_with_retries()
                    report["arm"] = (
                        f"MELFA {self.controller} at {self.arm.address[0]}:{self.arm.address[1]}, "
                        f"cycle {self.cycle_s * 1000:.1f} ms, lost {self.arm.lost_total} packets, "
                        f"late {self.arm.late_total}"
                    )
                elif name == "gripper":
                    st = self.gripper.status()
                    report["gripper"] = (
                        f"Robotiq 2F on {self.gripper.bus.port_name} slave {self.gripper.slave}: "
                        f"gSTA {st.activation_state}, gOBJ {st.object_state}, gFLT {st.fault}, "
                        f"keepalive {self.gripper.keepalive_failures} failed polls"
                    )
                else:
                    w = self.ft.wrench()
                    desc = getattr(self.ft, "describe", lambda: {})()
                    where = desc.get("device", getattr(self.ft, "port_name", ""))
                    firmware = f" firmware {desc['firmware']}" if "firmware" in desc else ""
                    report["ft_sensor"] = f"{self.ft_kind} {where}{firmware}: Fz {w.fz:.2f} N"
            except DeviceError as exc:
                self._down[name] = str(exc)
                report[name] = down(str(exc))
                report["ok"] = False
        return report

    def _null_with_retries(self, attempts: int = 5) -> tuple[float, ...]:
        """A NULL exchange for the pre-cycle check; a late or lost reply is retried (one late
        reply is not a dead arm; ``max_lost_packets`` in a row is)."""
        for i in range(attempts):
            try:
                return self.arm.exchange_null()
            except DeviceTimeoutError:
                if i == attempts - 1:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        for _, device in self._devices():
            try:
                device.close()
            except Exception:  # close must be safe on a dead link, and twice
                pass

    # -------------------------------------------------------------------- wire
    def _wire_pose(self, T_w_ee: SE2, z_mm: float) -> np.ndarray:
        return np.array(
            [
                T_w_ee.x_mm,
                T_w_ee.y_mm,
                z_mm + self.surface_z_mm,
                180.0,
                0.0,
                T_w_ee.theta_deg + self.c_offset_deg,
            ]
        )

    def _exchange(self, target: np.ndarray) -> tuple[float, ...]:
        """One MOVE at the controller's cycle; a lost reply is tolerated (counted)."""
        try:
            self._pose = self._call("arm", self.arm.move, *map(float, target))
        except DeviceTimeoutError:
            self._down.pop("arm", None)  # one lost packet is not a dead robot
        return self._pose

    def _current(self) -> np.ndarray:
        if self._pose is None:
            self._pose = self._call("arm", self.arm.connect)
        return np.array(self._pose[:6], dtype=np.float64)

    def _poll_gripper(self) -> None:
        now = time.monotonic()
        if self._holding and now - self._last_grip_poll >= self.gripper_poll_s:
            self._last_grip_poll = now
            try:
                self._call("gripper", self.gripper.check_holding)
            except GraspLostError:
                self._holding = False
                raise

    # ------------------------------------------------------------------- motion
    def move_to(self, T_w_ee: SE2, z_mm: float) -> SE2:
        target = self._wire_pose(T_w_ee, z_mm)
        start = self._current()
        dist = float(np.linalg.norm(target[:3] - start[:3]))
        rot = abs((target[5] - start[5] + 180.0) % 360.0 - 180.0)
        steps = max(1, int(math.ceil(max(dist / (self.speed_mm_s * self.cycle_s), rot / 0.5))))
        delta = target - start
        delta[5] = (target[5] - start[5] + 180.0) % 360.0 - 180.0
        deadline = time.monotonic() + self.move_timeout_s
        tick = time.monotonic()
        i = 0
        while True:
            if self.context.estop.pending:  # hold where the arm is, within this cycle
                self.stop()
                self.context.estop.check("melfa arm: motion stopped")
            i = min(i + 1, steps)
            self._exchange(start + delta * (i / steps))
            self._poll_gripper()
            here = np.array(self._pose[:3])
            if i == steps and np.linalg.norm(here - target[:3]) <= self.tolerance_mm:
                break
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(
                    f"melfa arm: move to ({target[0]:.1f}, {target[1]:.1f}, {target[2]:.1f}) not "
                    f"reached within {self.move_timeout_s:.0f} s (at "
                    f"{here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})"
                )
            tick += self.cycle_s
            pause = tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        return self.pose()[0]

    def pose(self) -> tuple[SE2, float]:
        x, y, z, _a, _b, c = self._current()
        return SE2(float(x), float(y), float(c) - self.c_offset_deg), float(z) - self.surface_z_mm

    def stop(self) -> None:
        """Hold where the arm is: one MOVE to the last reported pose, sent at once without
        waiting for its reply or reconnecting (the controller also stops by itself when its
        packets stop)."""
        if self._pose is not None:
            self.arm.send_hold(*map(float, self._pose[:6]))

    # ------------------------------------------------------------------ gripper
    def grasp(self) -> bool:
        self._holding = bool(
            self._call("gripper", self.gripper.grasp, self.grip_speed, self.grip_force)
        )
        self._last_grip_poll = time.monotonic()
        return self._holding

    def ready_gripper(self) -> str:
        """Clear a major fault of the empty 2F by re-activation (the manual's reset for
        gFLT ≥ 0x08, e.g. 0x9 after a second without traffic), at the safe height where the
        fingers may open and close; a fault that re-activation does not clear raises."""
        if self._holding:
            return ""
        st = self._call("gripper", self.gripper.clear_major_fault)
        if st is None:
            return ""
        return (
            f"melfa gripper: fault {st.fault:#x} ({st.fault_text()}) cleared by re-activation "
            "at the safe height before the grasp"
        )

    def release(self) -> None:
        self._holding = False
        self._call("gripper", self.gripper.release)

    def wrench(self) -> Wrench:
        self._wrench = self._call("ft_sensor", self.ft.wrench)
        return self._wrench

    def _tare(self, force_limit_n: float) -> Wrench:
        """The wrist wrench with the peg held in free air, the mean of ``TARE_SAMPLES``
        distinct frames (:func:`distinct_reads`): what the insertion subtracts (the sensor's
        drift, the peg's weight). Raises when its Fz is beyond ``TARE_LIMIT_SHARE`` of the
        force limit: something touches the peg, or the sensor needs zeroing, and either would
        falsify every force the insertion judges (a −15 N drift would let it push 35 N into
        a jam under a 20 N limit)."""
        reads = distinct_reads(self.wrench, TARE_SAMPLES, TARE_WINDOW_S)
        axes = ("fx", "fy", "fz", "tx", "ty", "tz")
        tare = Wrench(0.0, *(float(np.mean([getattr(r, a) for r in reads])) for a in axes))
        if abs(tare.fz) > TARE_LIMIT_SHARE * force_limit_n:
            raise DeviceError(
                f"melfa ft_sensor: Fz {tare.fz:.1f} N with the peg in free air before the "
                f"insertion, beyond {TARE_LIMIT_SHARE:.0%} of the {force_limit_n:.1f} N force "
                "limit: something touches the peg, or the sensor needs zeroing"
            )
        return tare

    # ---------------------------------------------------------------- insertion
    def stiffness_insert(self, recipe) -> InsertionResult:
        """The admittance insertion of the module doc, one MOVE per controller cycle.

        Long because it is one control loop: each branch is a stop condition (e-stop, force
        limit, seated, stall, timeout) checked in a fixed order once per control period;
        split, the order and the one-period reaction would no longer be visible in one place.
        """
        if not self._holding:
            raise GraspLostError("melfa gripper: no part held at insertion")
        proc, hole = recipe.process, recipe.hole
        stroke = hole.chamfer_mm / math.tan(math.radians(hole.chamfer_angle_deg))
        stroke += proc.insertion_depth_mm
        f_push = self.push_fraction * proc.force_limit_n
        k_lateral = proc.lateral_stiffness_n_per_mm  # N/mm, the recipe's
        tare = self._tare(proc.force_limit_n)  # at the pre-insert height: the peg in free air
        start = self._current()
        cmd = start.copy()
        trace: list[Wrench] = []
        t0 = tick = prev = time.monotonic()
        best_depth, best_t = -math.inf, t0
        max_force = 0.0

        def result(
            success: bool, cause: str, depth: float, estop=False, at_limit=False
        ) -> InsertionResult:
            self.stop()
            detail = {"stroke_mm": stroke, "push_force_n": f_push, "samples": len(trace),
                      "ft_tare_fz_n": tare.fz}  # fmt: skip
            return InsertionResult(success, cause, depth, max_force, trace, detail, estop, at_limit)

        while True:
            if self.context.estop.pending:
                req = self.context.estop.requests[-1]
                depth = -(self._pose[2] - self.surface_z_mm)
                cause = f"emergency stop at {depth:.2f} mm: {req.reason} ({req.source})"
                return result(False, cause, depth, estop=True)
            w = tared(self.wrench(), tare)
            self._poll_gripper()
            now = time.monotonic()
            depth = -(self._pose[2] - self.surface_z_mm)
            depth_cmd = -(cmd[2] - self.surface_z_mm)
            trace.append(Wrench(now - t0, w.fx, w.fy, w.fz, w.tx, w.ty, w.tz, depth, depth_cmd))
            max_force = max(max_force, w.fz)
            if w.fz > proc.force_limit_n:
                return result(
                    False,
                    f"force limit: Fz {w.fz:.1f} N > limit {proc.force_limit_n:.1f} N at "
                    f"{depth:.2f} mm",
                    depth,
                    at_limit=True,
                )
            if depth >= stroke - self.depth_tol:
                return result(True, "inserted", depth)
            if depth > best_depth + 0.01 or self.arm.lost:  # no reply: no evidence of a stall
                best_depth, best_t = max(depth, best_depth), now
            elif now - best_t > self.stall_s:
                stalled = f"no progress for {self.stall_s:.1f} s at Fz {w.fz:.1f} N"
                if depth < 0.05:  # the tip never entered the lead-in
                    cause = f"stopped on the hole face, the tip missed the chamfer: {stalled}"
                    return result(False, cause, max(depth, 0.0) + 0.0)
                return result(
                    False, f"jammed at {depth:.2f} mm of {stroke:.2f} mm: {stalled}", depth
                )
            if now - t0 > self.ins_timeout_s:
                return result(False, f"insertion timed out at {depth:.2f} mm", depth)
            v_z = self.ins_speed * float(np.clip(1.0 - w.fz / f_push, -1.0, 1.0))
            dt = min(now - prev, 5 * self.cycle_s)  # a late cycle must not jump the stroke
            prev = now
            cmd[2] -= v_z * dt
            cmd[0] = start[0] + w.fx / k_lateral
            cmd[1] = start[1] + w.fy / k_lateral
            self._exchange(cmd)
            tick += self.cycle_s
            pause = tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
