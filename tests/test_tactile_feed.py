"""The loopback cell's tactile feed: a press rendered across the end of its cycle is dropped,
not streamed into the next cycle (where the camera plugin would read it as the next press)."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np

from cell.geometry import SE2
from plugins.simulators.loopback_cell import TactileFeed

WAIT_S = 60.0  # generous: the feed's thread may be starved on a loaded machine


class PressedWorld:
    """A world whose gel presses ``part`` (or nothing) at a pose the test sets."""

    def __init__(self) -> None:
        self.part: str | None = "peg"
        self.pose = (0.0, 0.0, 0.0)

    def touched_part(self) -> str | None:
        return self.part

    def pose_key(self) -> tuple[float, float, float]:
        return self.pose


class HeldSensor:
    """A sensor whose renders wait until the test lets them finish."""

    def __init__(self) -> None:
        self.rendering = threading.Event()
        self.finish = threading.Event()

    def background(self) -> SimpleNamespace:
        return SimpleNamespace(image=np.zeros((4, 4, 3), np.uint8))

    def capture(self, kind: str) -> SimpleNamespace:
        self.rendering.set()
        assert self.finish.wait(WAIT_S)
        image = np.full((4, 4, 3), 200, np.uint8)
        return SimpleNamespace(image=image, truth=SimpleNamespace(T_s_part=SE2(1.0, 2.0, 0.0)))


def wait_for(condition) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, "the feed did not get there"
        time.sleep(0.01)


def test_a_press_still_rendering_when_the_cycle_ends_is_dropped_not_streamed(tmp_path):
    world, sensor = PressedWorld(), HeldSensor()
    feed = TactileFeed(world, sensor, tmp_path, n_bg=2)
    try:
        assert sensor.rendering.wait(WAIT_S)  # the last cycle's peg press is being rendered
        world.part = None  # the cell faulted and retreated; the next cycle starts
        feed.new_cycle()
        sensor.finish.set()
        wait_for(lambda: feed.dropped_stale == 1)
        assert sorted(p.name for p in tmp_path.glob("*.png")) == ["000000.png", "000001.png"]
        assert feed.truth == {} and feed.rendered == 0

        world.part, world.pose = "hole", (5.0, 0.0, 0.0)  # the new cycle's own press
        wait_for(lambda: feed.rendered == 1)
        assert sorted(p.name for p in tmp_path.glob("*.png"))[-1] == "000002.png"
        assert set(feed.truth) == {"hole"} and feed.dropped_stale == 1
    finally:
        sensor.finish.set()
        feed.close()
