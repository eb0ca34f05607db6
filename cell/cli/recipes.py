"""``cell recipes`` and ``cell plugins``: validate recipes and cell configs, print their
schemas, list installed plugins."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.table import Table

from cell import registry
from cell.cli.app import (
    err,
    out,
    plugins_app,
    recipes_app,
)
from cell.cli.textout import show
from cell.errors import RecipeError


@recipes_app.command("validate")
def recipes_validate(
    paths: list[str] = typer.Argument(
        ..., help="recipe or cell YAML files, or names (./recipes, then the shipped ones)"
    ),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
) -> None:
    """Validate files; prints OK or every error with file, field path and expectation.

    Exit 0 when every file is valid, 1 when any is not."""
    from cell.locate import locate
    from cell.recipe import load_any

    results = []
    for name in paths:
        try:
            p = _locate_any(name, locate)
            obj = load_any(p)
        except RecipeError as exc:
            results.append({"file": name, "ok": False, "error": str(exc)})
            if not json_out:
                err.print(str(exc), highlight=False, markup=False)
            continue
        entry = {"file": str(p), "ok": True, "kind": type(obj).__name__, "name": obj.name}
        if hasattr(obj, "clearance_mm"):
            entry["clearance_mm"] = round(obj.clearance_mm(), 4)
            entry["symmetry"] = obj.symmetry.label()
            entry["reversal_touch"] = obj.reversal_touch
        results.append(entry)
        if not json_out:
            extra = (
                f" (clearance {entry['clearance_mm']:.3f} mm, symmetry {entry['symmetry']}"
                + (", reversal touch" if entry["reversal_touch"] else "")
                + ")"
                if "clearance_mm" in entry
                else ""
            )
            out.print(f"OK {p}: {entry['kind']} {obj.name!r}{extra}", highlight=False)
    if json_out:
        sys.stdout.write(json.dumps(results, indent=2) + "\n")
    raise typer.Exit(0 if all(r["ok"] for r in results) else 1)


def _locate_any(name: str, locate) -> Path:
    """A file as written, else a connector name, else a cell name."""
    try:
        return locate(name, "connectors")
    except RecipeError:
        try:
            return locate(name, "cells")
        except RecipeError:
            pass
        raise


@recipes_app.command("schema")
def recipes_schema() -> None:
    """Print the JSON Schemas of connector recipes and cell configs."""
    from cell.recipe import json_schemas

    print(json.dumps(json_schemas(), indent=2))


@plugins_app.command("list")
def plugins_list(
    json_out: bool = typer.Option(False, "--json", help="print the plugins as JSON"),
) -> None:
    """Show every plugin found through entry points, with its origin."""
    if json_out:
        doc = [info.__dict__ for info in registry.available()]
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    t = Table("role", "name", "target", "from")
    for info in registry.available():
        t.add_row(info.role, info.name, info.target, f"{info.distribution} {info.version}")
    show(out, t)
