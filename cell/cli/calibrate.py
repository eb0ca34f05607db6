"""``cell calibrate``: retrain a gradient model from rendered ball presses, or calibrate a
real sensor from its own (``--from``, a GelSight SDK calibration folder)."""

from __future__ import annotations

from pathlib import Path

import typer

from cell.cli.app import (
    ADDRESS_OPTION,
    CELL_HELP,
    EXECUTOR_OPTION,
    WORKERS_OPTION,
    _executor,
    _fail,
    calibrate_app,
    err,
    out,
    progress_bar,
)


def _render_progress(runner, label: str, total: int, render):
    """Run ``render(progress_callback)`` under a progress bar on stderr, then close the
    executor ``runner`` the renders ran on."""
    try:
        with progress_bar(label) as progress:
            task = progress.add_task("render", total=total)
            return render(lambda i: progress.update(task, completed=i))
    finally:
        runner.close()


@calibrate_app.callback()
def calibrate(
    ctx: typer.Context,
    model: str = typer.Option("mlp", help="gradient model to train: lut, mlp or cnn"),
    frames: int | None = typer.Option(
        None,
        min=5,
        help="simulated presses (default: 50 spheres for lut/mlp, 280 primitives for cnn)",
    ),
    seed: int = typer.Option(0, help="seed of press positions, depths and noise"),
    epochs: int = typer.Option(40, min=1, help="MLP epochs"),
    steps: int | None = typer.Option(
        None,
        min=1,
        help="CNN optimiser steps, batches of 8 crops (default: 1200 from "
        "scratch; with --from, 300 of fine-tuning the shipped CNN)",  # fmt: skip
    ),
    height_weight: float = typer.Option(
        0.0,
        min=0.0,
        help="CNN: weight of the integrated-height L1 in the loss (0 = gradients only; 0.02 "
        "measured worse on development poses)",
    ),
    output: Path | None = typer.Option(
        None,
        "--out",
        "--output",
        help="weights file (default: calibrations/<model>.npz here, or with --from "
        "CALIB_DIR/touch2insert-<model>.npz); its identity goes beside it as .json",
    ),
    overwrite_shipped: bool = typer.Option(
        False, "--overwrite-shipped", help="write the shipped weights (default: never)"
    ),
    from_dir: Path | None = typer.Option(
        None,
        "--from",
        help="calibrate a real sensor from its ball presses: a GelSight SDK calibration "
        "folder (background.png, catalog.csv, <d>mm/<n>/gelsight.png, label.npz where "
        "labelled; unlabelled presses are labelled automatically)",
    ),
    mm_per_pixel: float = typer.Option(
        0.0634, min=0.005, max=0.5, help="--from: the sensor's pixel size (GelSight Mini: 0.0634)"
    ),
    serial: str = typer.Option("unknown", help="--from: the sensor's serial, for the identity"),
    label_only: bool = typer.Option(
        False,
        "--label-only",
        help="--from: label the presses and write the unsure ones out "
        "for checking (labels-to-check.csv and .png in CALIB_DIR); no training",  # fmt: skip
    ),
    accept_labels: Path | None = typer.Option(
        None,
        "--accept-labels",
        help="--from: write the circles of an edited "
        "labels-to-check.csv as label.npz first",  # fmt: skip
    ),
    executor: str = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    workers: int | None = WORKERS_OPTION,
) -> None:
    """Retrain a gradient model from scratch on simulated presses (never on connectors).

    lut and mlp: 4 mm sphere presses labelled from the rig's annotation, as a real sensor is
    calibrated. cnn: generic primitives (spheres, punches, boxes, ridges, plates with
    openings, bumps) labelled with the rendered gel gradients, as the paper trains it.
    With --executor ray the presses are rendered as Ray tasks (the same presses); training
    runs here.
    """
    if ctx.invoked_subcommand is not None:
        return  # `cell calibrate collect`: the group's options are not this call's
    from plugins.estimator import calibration
    from plugins.estimator.gradient_models import MODELS, WEIGHTS_DIR

    if model not in MODELS:
        _fail(f"unknown gradient model {model!r}; known: {sorted(MODELS)}")
    shipped_weights = WEIGHTS_DIR / f"{model}.npz"
    if overwrite_shipped and output is None:
        output = shipped_weights
    default = Path("calibrations") / f"{model}.npz"
    if from_dir is not None:
        default = from_dir / f"touch2insert-{model}.npz"
    path = output or default
    if path.resolve() == shipped_weights.resolve() and not overwrite_shipped:
        _fail(f"--out {path} is the shipped {model} weights: --overwrite-shipped replaces them")
    if from_dir is None and (label_only or accept_labels):
        _fail("--label-only and --accept-labels are for --from CALIB_DIR")
    if from_dir is not None:
        _calibrate_from(from_dir, model, mm_per_pixel, seed, (epochs, steps or 300), serial,
                        path, (label_only, accept_labels))  # fmt: skip
        return
    runner = _executor(executor, address, workers)  # closed once the presses are rendered
    if model == "cnn":
        from plugins.estimator.primitives import primitive_presses

        n = frames or 280
        presses, background = _render_progress(
            runner,
            "rendering primitives",
            n,
            lambda cb: primitive_presses(n, seed, progress=cb, executor=runner),
        )
        trained, mae = calibration.train_cnn(
            presses, background, seed, steps or 1200, log=out.print, height_weight=height_weight
        )
    else:
        n = frames or 50
        data, background = _render_progress(
            runner,
            "rendering presses",
            n,
            lambda cb: calibration.sphere_presses(n, seed, progress=cb, executor=runner),
        )
        out.print(
            "OpenCV contact-circle detection vs. annotation: median "
            f"{calibration.median_detection_error_px(data):.1f} px "
            f"(labels use the annotation)"
        )
        if model == "lut":
            trained, mae = calibration.train_lut(data, background)
        else:
            trained, mae = calibration.train_mlp(data, background, seed, epochs, log=out.print)
    path.parent.mkdir(parents=True, exist_ok=True)
    trained.save(path)
    out.print(f"training L1 {mae:.4f} px/px; wrote {path} ({path.stat().st_size / 1024:.0f} kB)")
    _write_simulated_identity(model, trained, n, seed, mae, path)


def _write_simulated_identity(model: str, trained, n: int, seed: int, mae: float, path: Path):
    """The identity beside simulated weights, measured on sphere presses of another seed."""
    from cell import __version__
    from plugins.estimator.calibration import sphere_presses
    from plugins.estimator.folder_calibration import simulated_identity

    count, other = max(10, min(50, n)), seed + 101
    frames, background = sphere_presses(count, other)
    identity = simulated_identity(model, trained, frames, background, mae,
                                  f"{count} presses, seed {other}")  # fmt: skip
    identity.software = f"touch2insert {__version__}"
    out.print(f"held-out MAE {identity.held_out_mae:.4f} px/px on {count} sphere presses; "
              f"wrote {identity.write(path)}")  # fmt: skip


def _calibrate_from(folder: Path, model: str, mm_per_pixel: float, seed: int,
                    training: tuple[int, int], serial: str, path: Path,
                    review: tuple[bool, Path | None]) -> None:  # fmt: skip
    """``cell calibrate --from``: label, train, measure on held-out presses, write; with
    ``review`` (label only, an edited labels file to accept) the labelling step alone."""
    from cell.errors import CellError
    from plugins.estimator.calibration_folder import read_folder
    from plugins.estimator.folder_calibration import calibrate_folder, label_presses
    from plugins.estimator.label_review import accept_review, read_review

    label_only, accepted = review
    try:
        data = read_folder(folder)
        if accepted is not None:
            known = {p.reldir for p in data.presses}
            written = accept_review(folder, read_review(accepted), known)
            out.print(f"wrote {len(written)} label.npz from {accepted}")
            data = read_folder(folder)
        if label_only:
            labelled, unsure = label_presses(data)
            _print_labels(folder, len(data.presses), labelled, unsure)
            return
        epochs, steps = training  # the MLP's epochs, the CNN's fine-tuning steps
        done = calibrate_folder(data, model, mm_per_pixel, seed, epochs, serial, steps,
                                log=out.print)  # fmt: skip
    except (CellError, ValueError) as exc:
        _fail(str(exc))
    _print_labels(folder, len(data.presses), done.labelled, done.unsure)
    _report_calibration(done, mm_per_pixel, path)


def _print_labels(folder: Path, count: int, labelled, unsure) -> None:
    """How the presses were labelled; the unsure ones written out for a person to check."""
    from plugins.estimator.label_review import write_review

    auto = sum(p.source == "auto" for p in labelled)
    out.print(f"{count} presses: {len(labelled) - auto} labelled by hand, {auto} "
              f"automatically, {len(unsure)} set aside")  # fmt: skip
    for u in unsure:
        out.print(f"  set aside {u.press.reldir}: {u.reason}")
    if unsure:
        csv_path, sheet = write_review(folder, unsure)
        out.print(f"check them on {sheet}, correct {csv_path} (use: yes/no) and run again "
                  f"with --accept-labels {csv_path}")  # fmt: skip


def _report_calibration(done, mm_per_pixel: float, path: Path) -> None:
    """Print the held-out figures and the scale check; write the weights and identity."""
    from cell import __version__
    from plugins.estimator.folder_calibration import SCALE_TOLERANCE

    ident = done.identity
    ident.software = f"touch2insert {__version__}"
    out.print(f"trained on {ident.presses_trained}, held out {ident.presses_held_out}: "
              f"training loss {ident.train_mae:.4f}, held-out gradient MAE "
              f"{ident.held_out_mae:.4f} px/px (contact pixels)")  # fmt: skip
    ratio = ident.recovered_radius_ratio
    out.print(f"ball radius recovered from the held-out gradients: {ratio:.3f} × the declared")
    if abs(ratio - 1.0) > SCALE_TOLERANCE:
        out.print(f"warning: {abs(ratio - 1) * 100:.1f} % off: the labels or --mm-per-pixel "
                  f"({mm_per_pixel}) are wrong; the gradients imply {mm_per_pixel / ratio:.4f} "
                  "mm/px")  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    done.model.save(path)
    written = ident.write(path)
    out.print(f"wrote {path} and {written} in {done.seconds:.0f} s")


@calibrate_app.command("collect")
def collect(
    cell: str = typer.Option(..., "--cell", help=CELL_HELP + " (its sensor takes the presses)"),
    ball_diameter_mm: float = typer.Option(..., min=1.0, max=20.0, help="the ball's diameter"),
    out_dir: Path = typer.Option(..., "--out", help="the calibration folder to write (new)"),
    presses: int = typer.Option(50, min=1, help="presses to take (gs_sdk: about 50)"),
    every: float | None = typer.Option(
        None,
        min=0.0,
        help="take a press every S seconds (default: when Enter is pressed; "
        "q then Enter stops early)",  # fmt: skip
    ),
    recipe: str = typer.Option("usb_c", help="recipe the sensor plugin is built with"),
) -> None:
    """Collect ball presses with this cell's sensor into the GelSight SDK's layout: the
    averaged background first (nothing on the gel), then one press per Enter (or every S s),
    for `cell calibrate --from`."""
    import time

    from cell.errors import CellError
    from cell.runner import resolve_cell, resolve_recipe
    from plugins.estimator.calibration_collect import collect_presses

    def wait(i: int) -> bool:
        if every is not None:
            if i:
                time.sleep(every)
            return True
        err.print(f"press {i + 1} of {presses}: press the ball on the gel, then Enter (q: stop)")
        return input().strip().lower() != "q"

    def shown(n: int) -> None:
        err.print(f"captured {n} of {presses}")

    err.print("background: keep the gel free of contact")
    try:
        folder = collect_presses(resolve_cell(cell), resolve_recipe(recipe), ball_diameter_mm,
                                 out_dir, presses, wait, shown)  # fmt: skip
    except CellError as exc:
        _fail(str(exc))
    out.print(f"wrote {folder}: calibrate with `cell calibrate --from {folder}`")
