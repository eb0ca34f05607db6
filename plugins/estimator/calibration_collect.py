"""Collect ball presses with the cell's own sensor plugin, into the GelSight SDK's layout
(``cell calibrate collect``): the averaged no-contact background first, then one frame per
press when the caller's ``wait`` returns (Enter pressed, or a timer), written as the SDK's
``collect_data`` writes them, ready for ``cell calibrate --from``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from cell import registry
from cell.contracts import PluginContext
from cell.environment import open_environment
from cell.errors import CellError
from cell.recipe import load_cell, load_recipe
from plugins.estimator.calibration_folder import (
    CATALOG,
    Press,
    press_reldir,
    write_folder,
)

#: sensor plugins that cannot be calibrated from ball presses (they render connectors)
SIMULATED_SENSORS = ("taxim_sim",)


def collect_presses(
    cell_path: Path,
    recipe_path: Path,
    diameter_mm: float,
    out: Path,
    count: int,
    wait: Callable[[int], bool],
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Capture ``count`` presses of a ``diameter_mm`` ball into ``out``. Before press ``i``,
    ``wait(i)`` returns when the ball is pressed (False: stop early, keeping the presses
    taken). A folder that already holds a catalog is refused (nothing is written over)."""
    if (out / CATALOG).exists():
        raise CellError(f"{out / CATALOG}: a calibration folder is already there; choose "
                        "another --out")  # fmt: skip
    recipe, cell = load_recipe(recipe_path), load_cell(cell_path)
    if cell.sensor.plugin in SIMULATED_SENSORS:
        raise CellError(
            f"{cell_path}: the {cell.sensor.plugin} sensor renders connectors, not ball "
            "presses: `cell calibrate` calibrates the simulated sensor"
        )
    with open_environment(recipe, cell, seed=0) as environment:
        cell = environment.wired(cell)
        context = PluginContext(recipe, 0, environment.context_world)
        sensor = registry.build("sensor", cell.sensor, context)
        try:
            sensor.connect()
            background = sensor.background().image
            presses = []
            for i in range(count):
                if not wait(i):
                    break
                image = sensor.capture("peg").image
                presses.append(Press(press_reldir(diameter_mm, i), diameter_mm, image, None))
                if progress:
                    progress(i + 1)
        finally:
            sensor.close()
    if not presses:
        raise CellError("no press was captured: nothing written")
    write_folder(out, background, presses)
    return out
