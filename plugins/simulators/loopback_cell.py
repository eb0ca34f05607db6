"""The loopback cell: every device simulator on this machine, sharing one world.

A cell config with a ``loopback:`` section runs the real plugins (``melfa`` robot,
``gelsight_mini`` sensor) against these simulators instead of hardware: the MELFA controller
on UDP 127.0.0.1, the Robotiq gripper and FT 300 on pty pairs, the ATI Net CAN on a
python-can ``virtual`` bus, and a tactile feed that renders, with Taxim, what the gel
touches and writes it as numbered PNGs into a folder the camera plugin follows — its replay
path. Plugin params written ``loopback:NAME`` are replaced with the simulator's address
(``melfa`` → UDP port, ``gripper``/``ft300`` → pty path, ``ati_netcan`` → CAN channel,
``tactile`` → ``follow:FOLDER``).

:meth:`kill` stops one simulator as a pulled cable or a crashed controller would.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cell.contracts import PluginContext
from cell.environment import Environment
from cell.errors import RecipeError
from cell.geometry import SE2
from cell.recipe import CellConfig, ConnectorRecipe
from cell.world import SimWorld
from plugins.robot.sim_robot import SimRobot
from plugins.sensor.taxim_sensor import TaximSensor, no_contact_image, render
from plugins.simulators.ati_netcan import AtiNetCanSimulator
from plugins.simulators.loopback_world import LoopbackWorld
from plugins.simulators.melfa_mxt import MelfaSimulator
from plugins.simulators.robotiq_ft300 import FT300Simulator
from plugins.simulators.robotiq_gripper import RobotiqSimulator

PREFIX = "loopback:"


class TactileFeed:
    """Renders a frame on every press of the gel on a part; writes N backgrounds per cycle.

    A render takes 0.2 s to over a second on a loaded machine, so a cycle can end (a fault,
    the safe state) and the next one begin while a press of the last is still being
    rendered. Every frame belongs to a cycle (``generation``): a render that finishes after
    its cycle ended is dropped (``dropped_stale``), never streamed into the next cycle, where
    the camera plugin would read it as the next press.
    """

    def __init__(self, world: LoopbackWorld, sensor: TaximSensor, folder: Path, n_bg: int):
        self.world, self.sensor, self.folder, self.n_bg = world, sensor, folder, n_bg
        self.number = 0
        self.rendered = 0
        self.dropped_stale = 0  # renders finished after their cycle ended, not written
        self.generation = 0  # the cycle the frames being written belong to
        self.truth: dict[str, SE2] = {}  # SIMULATION TRUTH: T_s_part of the last press per kind
        self.error: str | None = None
        self._lock = threading.Lock()  # the folder, the frame number, truth and generation
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _write(self, image_rgb: np.ndarray) -> None:
        """Write the next numbered frame (called with the lock held)."""
        tmp = self.folder / f".{self.number:06d}.tmp.png"
        cv2.imwrite(str(tmp), np.ascontiguousarray(image_rgb[:, :, ::-1]))
        tmp.rename(self.folder / f"{self.number:06d}.png")  # atomic: never a half-written frame
        self.number += 1

    def new_cycle(self) -> None:
        """Drop unread frames of the last cycle, then stream the no-contact backgrounds."""
        with self._lock:
            self.generation += 1
            for p in self.folder.glob("*.png"):
                p.unlink()
            self.truth = {}
            for _ in range(self.n_bg):
                self._write(self.sensor.background().image)

    def _publish(self, generation: int, kind: str, frame) -> None:
        """Stream one rendered press, unless its cycle ended while it was being rendered."""
        with self._lock:
            if generation != self.generation:
                self.dropped_stale += 1
                return
            self.truth[kind] = frame.truth.T_s_part
            self._write(frame.image)
            self.rendered += 1

    def _run(self) -> None:
        last = None
        while not self._stop:
            generation = self.generation
            kind = self.world.touched_part()
            key = (generation, kind, self.world.pose_key()) if kind else None
            if key is not None and key != last:
                try:
                    frame = self.sensor.capture(kind)
                except Exception as exc:  # the feed dies like a camera would; capture times out
                    self.error = str(exc)
                    return
                self._publish(generation, kind, frame)
            last = key
            time.sleep(0.01)

    def close(self) -> None:
        self._stop = True
        self._thread.join(5.0)


class LoopbackCell(Environment):
    """Starts the simulators, wires their addresses into the cell config, resets per cycle."""

    def __init__(self, recipe: ConnectorRecipe, cell: CellConfig, seed: int):
        if cell.loopback is None or cell.simulation is None:
            raise RecipeError(
                f"cell {cell.name!r}: a loopback cell needs both loopback: and simulation:"
            )
        self.recipe, self.cell, self.seed = recipe, cell, seed
        lb, f = cell.loopback, cell.frames
        contact = SimRobot.contact_params(dict(lb.contact))
        self.world = LoopbackWorld(
            f.T_w_hole_nominal.to_se2(),
            f.T_w_jig.to_se2(),
            f.T_ee_sensor.to_se2(),
            np.random.default_rng(seed),
            recipe=recipe,
            contact_params=contact,
            surface_z_mm=lb.surface_z_mm,
        )
        jig = f.T_w_jig.to_se2()
        self.world.T_w_ee, self.world.z_ee_mm = jig, f.safe_height_mm
        start = (jig.x_mm, jig.y_mm, f.safe_height_mm + lb.surface_z_mm, math.pi, 0.0)
        self.melfa = MelfaSimulator(
            step_mm=5.0,
            pose=(*start, math.radians(jig.theta_deg), 0.0, 0.0),
            on_pose=self.world.arm_moved,
        )
        self.gripper = RobotiqSimulator(
            object_probe=self.world.close_fingers, on_open=self.world.open_fingers
        )
        self.ft300 = FT300Simulator(wrench_source=self.world.wrist_wrench)
        self.can_channel = f"touch2insert-loopback-{uuid.uuid4().hex[:8]}"
        self.ati = AtiNetCanSimulator(self.can_channel, wrench_source=self.world.wrist_wrench)
        self.folder = Path(tempfile.mkdtemp(prefix="touch2insert-tactile-"))
        sensor = TaximSensor(dict(lb.tactile), PluginContext(recipe, seed, self.world))
        n_bg = int(cell.sensor.params.get("background_frames", 10))
        no_contact_image()  # compile Taxim's renderer before the first press (about 5 s)
        render(np.full((240, 320), 10.0), recipe.process.press_depth_mm)
        self.feed = TactileFeed(self.world, sensor, self.folder, n_bg)
        self.alive = {n: True for n in ("melfa", "gripper", "ft300", "ati_netcan", "tactile")}

    def addresses(self) -> dict[str, Any]:
        return {
            "melfa": self.melfa.port,
            "gripper": self.gripper.port,
            "ft300": self.ft300.port,
            "ati_netcan": self.can_channel,
            "tactile": f"follow:{self.folder}",
        }

    def wired(self, cell: CellConfig) -> CellConfig:
        """The cell config with every ``loopback:NAME`` param replaced by its address."""
        addresses = self.addresses()

        def sub(value: Any, where: str) -> Any:
            if isinstance(value, dict):
                return {k: sub(v, f"{where}.{k}") for k, v in value.items()}
            if isinstance(value, list):
                return [sub(v, f"{where}[{i}]") for i, v in enumerate(value)]
            if isinstance(value, str) and value.startswith(PREFIX):
                name = value[len(PREFIX) :]
                if name not in addresses:
                    raise RecipeError(
                        f"cell {cell.name!r}: {where}: unknown loopback device {name!r}; "
                        f"known: {sorted(addresses)}"
                    )
                return addresses[name]
            return value

        update = {}
        for role in ("sensor", "robot", "estimator", "logger"):
            choice = getattr(cell, role)
            params = sub(dict(choice.params), f"{role}.params")
            update[role] = choice.model_copy(update={"params": params})
        return cell.model_copy(update=update)

    def new_cycle(self, cycle: int) -> None:
        """The next cycle's world: a fresh peg in the jig, the hole perturbed (seeded)."""
        w = self.world
        with w.lock:
            w.rng, w.T_w_hole = SimWorld.cycle_hole(self.cell, self.seed, cycle)
            w.peg_in_jig, w.peg_in_gripper = True, None
        w.reset_cycle()
        if self.alive["tactile"]:
            self.feed.new_cycle()

    def true_T_sp_sh(self) -> SE2 | None:
        """SIMULATION TRUTH: the peg-to-hole map of the last two presses, for error reports."""
        t = self.feed.truth
        if "peg" in t and "hole" in t:
            return t["hole"] @ t["peg"].inverse()
        return None

    def kill(self, name: str) -> None:
        """Stop one simulator dead: the controller stops answering, the adapter is pulled."""
        if name == "melfa":
            self.melfa.silent = True
        elif name == "gripper":
            self.gripper.unplug()
        elif name == "ft300":
            self.ft300.unplug()
        elif name == "ati_netcan":
            self.ati.mode = "silent"
        elif name == "tactile":
            self.feed.close()
        else:
            raise ValueError(f"no loopback device {name!r}")
        self.alive[name] = False

    def close(self) -> None:
        for closer in (self.feed.close, self.melfa.close, self.gripper.close, self.ft300.close):
            closer()
        self.ati.close()
        shutil.rmtree(self.folder, ignore_errors=True)
