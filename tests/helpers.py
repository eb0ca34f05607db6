"""Helpers to build runners on temporary copies of recipes and cell configs."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from mcap.reader import make_reader

from tests.conftest import CONNECTORS, SIM_CELL


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def recipe_copy(tmp_path: Path, name: str = "usb_c", **process) -> Path:
    """A copy of a shipped recipe with some process parameters changed."""
    data = yaml.safe_load((CONNECTORS / f"{name}.yaml").read_text())
    data["process"].update(process)
    return write_yaml(tmp_path / f"{name}.yaml", data)


def cell_copy(tmp_path: Path, robot_params: dict | None = None, **top) -> Path:
    """A copy of the sim cell with robot params or top-level fields changed."""
    data = yaml.safe_load(SIM_CELL.read_text())
    data["robot"]["params"].update(robot_params or {})
    data.update(top)
    return write_yaml(tmp_path / "cell.yaml", data)


def states_and_outcome(path):
    """The states a cycle's log went through, and its outcome record."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        states, outcome = [], None
        for _, channel, message in reader.iter_messages():
            if channel.topic == "/cell/state":
                states.append(json.loads(message.data)["dest"])
            elif channel.topic == "/cell/outcome":
                outcome = json.loads(message.data)
    return states, outcome
