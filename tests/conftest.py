"""Shared fixtures: repository paths, recipes, and seeded helpers."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from cell.recipe import load_recipe
from plugins.sensor import taxim_sensor

# the log-signing key and anchors of the test session (and its subprocesses), never the user's
os.environ["TOUCH2INSERT_KEY_DIR"] = tempfile.mkdtemp(prefix="touch2insert-keys-")

ROOT = Path(__file__).resolve().parents[1]
CONNECTORS = ROOT / "recipes" / "connectors"
SIM_CELL = ROOT / "recipes" / "cells" / "sim.yaml"
#: half the extents (x, y) of the simulated GelSight Mini's view, mm, from the sim cell's
#: sensor plugin (:func:`cell.touch_policy.half_view_mm` of one of its frames)
MINI_HALF_VIEW_MM = (
    (taxim_sensor.WIDTH_PX - 1) / 2 * taxim_sensor.MM_PER_PIXEL,
    (taxim_sensor.HEIGHT_PX - 1) / 2 * taxim_sensor.MM_PER_PIXEL,
)


@pytest.fixture(scope="session")
def recipes():
    return {p.stem: load_recipe(p) for p in CONNECTORS.glob("*.yaml")}


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


def wait_until(condition, what: str, timeout_s: float = 20.0, poll_s: float = 0.01) -> None:
    """Poll ``condition`` until it holds; fail naming ``what`` after ``timeout_s``. The deadline
    is generous: a loaded machine delays threads, and a test must not hang on that luck."""
    import time

    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:.0f} s")
        time.sleep(poll_s)
