"""Robustness sweep (``cell bench estimation --sweep``): error against one nuisance at a time.

Swept, each from the cell's defaults: pixel noise (grey levels), illumination drift
(relative, per channel and frame), press depth (mm), and how much of the hole opening lies
outside the field of view (the hole moved along x). Poses: 16 of the paper's grid (the
same fixed subset as ``--poses 16``), rotations 0–315° for the view sweep.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from shapely.geometry import box

from bench.datasets import TouchDataset, paper_grid, touch_dataset
from bench.evaluation import Table, error_stats, estimation_errors, estimation_methods
from cell.executor import Executor, LocalExecutor
from cell.geometry import SE2
from cell.recipe import ConnectorRecipe
from plugins.sensor.taxim_sensor import HEIGHT_PX, MM_PER_PIXEL, WIDTH_PX

NOISE_SIGMA = (0.0, 1.0, 2.0, 4.0, 8.0)
ILLUMINATION = (0.0, 0.01, 0.03, 0.05, 0.1)
PRESS_DEPTH_MM = (0.4, 0.6, 0.8, 1.0, 1.2)
VIEW_OFFSET_MM = (0.0, 4.0, 6.0, 7.0, 8.0)


def fraction_outside(recipe, T_s_hole: SE2) -> float:
    """Share of the hole opening's area outside the sensor's field of view."""
    from shapely import affinity

    opening = recipe.hole.opening_polygon()
    placed = affinity.translate(
        affinity.rotate(opening, T_s_hole.theta_deg, origin=(0, 0)), T_s_hole.x_mm, T_s_hole.y_mm
    )
    hw, hh = WIDTH_PX * MM_PER_PIXEL / 2, HEIGHT_PX * MM_PER_PIXEL / 2
    inside = placed.intersection(box(-hw, -hh, hw, hh)).area / placed.area
    return max(0.0, float(1.0 - inside))


@dataclass(frozen=True)
class SweepCase:
    """One point of the sweep: a dataset rendered with one nuisance changed."""

    recipe: ConnectorRecipe
    dataset: TouchDataset
    parameter: str
    value: float
    #: the mean share of the hole opening outside the view (%), for the view sweep
    outside: float | None = None


def sweep_cases(recipes, seed: int) -> list[SweepCase]:
    """Every point of the sweep, in the table's order (datasets rendered or read from the
    cache here)."""
    grid = paper_grid()
    keep = sorted(np.random.default_rng(512).permutation(len(grid))[:16])
    poses = [grid[i] for i in keep]
    cases = []
    for recipe in recipes:
        base = touch_dataset(recipe, poses, seed)
        for s in NOISE_SIGMA:
            noisy = replace(base, noise_params=(s, 0.01, 0.01))
            cases.append(SweepCase(recipe, noisy, "pixel noise (grey)", s))
        for g in ILLUMINATION:
            drifted = replace(base, noise_params=(1.0, g, 0.01))
            cases.append(SweepCase(recipe, drifted, "illumination drift", g))
        for d in PRESS_DEPTH_MM:
            pressed = recipe.model_copy(
                update={"process": recipe.process.model_copy(update={"press_depth_mm": d})}
            )
            ds = touch_dataset(pressed, poses, seed)
            cases.append(SweepCase(pressed, ds, "press depth (mm)", d))
        for off in VIEW_OFFSET_MM:
            view_poses = [SE2(off, 0.0, float(a)) for a in range(0, 360, 45)]
            outside = 100.0 * float(np.mean([fraction_outside(recipe, p) for p in view_poses]))
            ds = touch_dataset(recipe, view_poses, seed)
            cases.append(SweepCase(recipe, ds, "hole offset x (mm)", off, outside))
    return cases


def sweep_case_errors(model: str, case: SweepCase) -> list:
    """touch2insert[``model``]'s errors on the case's poses (an executor task)."""
    method = estimation_methods(case.recipe, [model])[f"touch2insert[{model}]"]
    return estimation_errors(case.dataset, method, case.recipe.symmetry)


def sweep_table(
    recipes,
    seed: int,
    model: str = "mlp",
    progress: Callable[[], None] | None = None,
    executor: Executor | None = None,
    by_case: dict | None = None,
) -> tuple[Table, dict]:
    """Rows per (connector, parameter, value); also returns the series for plotting. With
    a Ray ``executor`` each point is a task: the same table. ``by_case`` (if given) gathers
    each swept parameter's pose errors (for :func:`bench.evaluation.reliability_table`)."""
    cases = sweep_cases(recipes, seed)
    runner = executor or LocalExecutor()
    found = runner.map(sweep_case_errors, model, cases, progress and (lambda _i: progress()))
    cols = ["connector", "parameter", "value", "hole outside %", "poses", "failed"]
    cols += ["trans mean", "trans p95", "rot mean", "rot p95"]
    table = Table(f"Robustness sweep: touch2insert[{model}], 16 poses each, seed {seed}", cols)
    series: dict = {}
    for case, errs in zip(cases, found, strict=True):
        if by_case is not None:
            key = (f"simulated Mini, {case.parameter}", f"touch2insert[{model}]")
            by_case.setdefault(key, []).extend(errs)
        row = error_stats(errs, case.recipe.symmetry.round)
        row.update(connector=case.recipe.name, parameter=case.parameter, value=case.value)
        row["hole outside %"] = case.outside
        table.rows.append({c: row.get(c) for c in cols})
        series.setdefault((case.recipe.name, case.parameter), []).append(
            (case.value, row["trans mean"])
        )
    table.notes.append(
        "One nuisance at a time; the others at the cell defaults (noise 1 grey level, drifts "
        "0.01, the recipe's press depth). A failed estimate counts as 10 mm / 180°."
    )
    return table, series


def sweep_figure(series: dict, folder: Path, clearances: dict[str, float] | None = None) -> Path:
    """Mean translation error against each swept parameter, one line per connector, with
    each connector's clearance (mm, from its recipe) as a dashed reference line in its
    colour: an error below the line still inserts. The legend sits below the panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cell.plotlegend import figure_legend_below

    clearances = clearances or {}
    params = sorted({p for _, p in series})
    names = sorted({n for n, _ in series})
    colours = {n: f"C{i % 10}" for i, n in enumerate(names)}
    fig, axes = plt.subplots(1, len(params), figsize=(3.2 * len(params), 3.0))
    for ax, param in zip(np.atleast_1d(axes), params, strict=True):
        for (name, p), pts in series.items():
            if p == param:
                ax.plot(*zip(*pts, strict=True), marker="o", color=colours[name], label=name)
        for name in names:
            if name in clearances:
                ax.axhline(clearances[name], color=colours[name], ls="--", lw=0.8,
                           label=f"{name} clearance {clearances[name]:.3f} mm")  # fmt: skip
        ax.set_xlabel(param)
        ax.set_ylabel("mean translation error (mm)")
        ax.set_yscale("log")
    figure_legend_below(fig, np.atleast_1d(axes)[0], ncol=4)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "sweep.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
