"""``cell estimate``: the hole's pose from recorded image files (peg, hole, no-contact)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from cell.cli.app import CELL_HELP, RECIPE_HELP, _fail, app, out
from cell.errors import CellError


@app.command()
def estimate(
    recipe: str = typer.Option(..., "--recipe", help=RECIPE_HELP),
    peg: Path = typer.Option(..., "--peg", help="the frame of the touched peg (PNG or JPEG)"),
    hole: Path = typer.Option(..., "--hole", help="the frame of the touched hole"),
    background: Path = typer.Option(..., "--background", help="a no-contact frame"),
    cell: str = typer.Option("sim", help=CELL_HELP + " (its estimator and sensor scale)"),
    calibration: Path | None = typer.Option(
        None,
        help="a sensor calibration (cell calibrate --from): the touch2insert estimator on it, "
        "at its pixel size",
    ),
    mm_per_pixel: float | None = typer.Option(
        None,
        min=0.005,
        max=0.5,
        help="the frames' pixel size (default: the calibration's, "
        "else the cell's sensor's)",  # fmt: skip
    ),
    json_out: bool = typer.Option(False, "--json", help="print the estimate as JSON"),
    report: Path | None = typer.Option(
        None,
        "--report",
        help="write estimate.json and overlay.png (the clouds on the hole "
        "frame) in this folder",  # fmt: skip
    ),
) -> None:
    """Estimate the hole's pose from three image files, as the cell would have from the
        same frames (exit 1 when the cell would not insert on it: low confidence, ambiguous, the
    opening cut by the view; the reason is printed)."""
    from cell.estimate_files import estimate_files, write_report
    from cell.recipe import load_cell, load_recipe
    from cell.runner import resolve_cell, resolve_recipe

    try:
        r = load_recipe(resolve_recipe(recipe))
        c = load_cell(resolve_cell(cell))
        found = estimate_files(peg, hole, background, r, c, calibration, mm_per_pixel)
    except CellError as exc:
        _fail(str(exc))
    doc = found.as_dict()
    written = write_report(found, report) if report is not None else []
    if json_out:
        sys.stdout.write(json.dumps(doc, default=str) + "\n")
    else:
        t = found.estimate.T_sp_sh
        out.print(f"{found.estimate.method}: x {t.x_mm:.3f} mm, y {t.y_mm:.3f} mm, "
                  f"θ {t.theta_deg:.2f}°, confidence {found.estimate.confidence:.3f} "
                  f"({found.mm_per_pixel:g} mm/px from the {found.scale_from})")  # fmt: skip
        if found.retouch:
            out.print(f"the cell would touch again, not insert: {found.retouch}")
        for path in written:
            out.print(f"wrote {path}")
    if found.retouch:
        raise typer.Exit(1)
