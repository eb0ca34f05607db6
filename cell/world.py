"""The simulated world: the truth that simulated plugins share and real cells do not have.

Holds the true poses (world frame ``w``, planar, mm and degrees) and a simulated clock, so no
simulated state sleeps on wall-clock time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cell.geometry import SE2


@dataclass
class SimWorld:
    """Ground truth of one simulated cycle."""

    T_w_hole: SE2
    T_w_jig: SE2
    T_ee_sensor: SE2
    rng: np.random.Generator
    T_w_ee: SE2 = field(default_factory=SE2)
    z_ee_mm: float = 50.0
    peg_in_gripper: SE2 | None = None  # T_ee_p while grasped
    peg_in_jig: bool = True
    clock_s: float = 0.0
    #: injected faults by plugin role ("sensor", "robot", "grasp"), and the simulated
    #: conditions "sensor_stall" (frames stop coming) and "obstruction_n" (debris in the hole
    #: resisting the insertion by that many N)
    faults: dict[str, str] = field(default_factory=dict)
    #: (simulated time s, callback): run once when the clock reaches the time (fault drivers)
    alarms: list[tuple[float, Callable[[], None]]] = field(default_factory=list)

    def advance(self, seconds: float) -> float:
        """Advance the simulated clock, firing the alarms it passes at their own time (the
        clock reads the alarm's time inside its callback); returns the new time (s)."""
        end = self.clock_s + seconds
        while self.alarms and min(a[0] for a in self.alarms) <= end:
            alarm = min(self.alarms, key=lambda a: a[0])
            self.alarms.remove(alarm)
            self.clock_s = max(self.clock_s, alarm[0])
            alarm[1]()
        self.clock_s = end
        return self.clock_s

    def T_w_sensor(self) -> SE2:
        return self.T_w_ee @ self.T_ee_sensor

    @staticmethod
    def cycle_hole(cell, seed: int, cycle: int) -> tuple[np.random.Generator, SE2]:
        """Cycle ``cycle``'s generator and true hole pose for a cell config with
        ``simulation:`` (seeded by ``(seed, cycle)``, so a run is reproducible per cycle)."""
        rng = np.random.default_rng([seed, cycle])
        sim = cell.simulation
        hole = SimWorld.perturbed_hole(
            cell.frames.T_w_hole_nominal.to_se2(), rng, sim.hole_offset_mm, sim.hole_rotation_deg
        )
        return rng, hole

    @staticmethod
    def perturbed_hole(
        nominal: SE2, rng: np.random.Generator, offset_mm: float, rotation_deg: float
    ) -> SE2:
        """The paper's real-robot protocol: Δx, Δy ~ U(−a, a) mm, Δθ ~ U(0, b) deg."""
        dx, dy = rng.uniform(-offset_mm, offset_mm, size=2)
        dth = rng.uniform(0.0, rotation_deg)
        return nominal @ SE2(float(dx), float(dy), float(dth))
