"""Shared fixtures: repository paths, recipes, and seeded helpers."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from cell.recipe import load_recipe

# the log-signing key and anchors of the test session (and its subprocesses), never the user's
os.environ["TOUCH2INSERT_KEY_DIR"] = tempfile.mkdtemp(prefix="touch2insert-keys-")

ROOT = Path(__file__).resolve().parents[1]
CONNECTORS = ROOT / "recipes" / "connectors"
SIM_CELL = ROOT / "recipes" / "cells" / "sim.yaml"


@pytest.fixture(scope="session")
def recipes():
    return {p.stem: load_recipe(p) for p in CONNECTORS.glob("*.yaml")}


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
