"""``cell calibrate``: retrain a gradient model from rendered ball presses."""

from __future__ import annotations

from pathlib import Path

import typer

from cell.cli.app import (
    ADDRESS_OPTION,
    EXECUTOR_OPTION,
    WORKERS_OPTION,
    _executor,
    _fail,
    app,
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


@app.command()
def calibrate(
    model: str = typer.Option("mlp", help="gradient model to train: lut, mlp or cnn"),
    frames: int | None = typer.Option(
        None,
        min=5,
        help="simulated presses (default: 50 spheres for lut/mlp, 280 primitives for cnn)",
    ),
    seed: int = typer.Option(0, help="seed of press positions, depths and noise"),
    epochs: int = typer.Option(40, min=1, help="MLP epochs"),
    steps: int = typer.Option(1200, min=1, help="CNN optimiser steps (batches of 8 crops)"),
    height_weight: float = typer.Option(
        0.0,
        min=0.0,
        help="CNN: weight of the integrated-height L1 in the loss (0 = gradients only; 0.02 "
        "measured worse on development poses)",
    ),
    output: Path | None = typer.Option(
        None, "--out", "--output", help="weights file (default: the shipped one)"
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
    from plugins.estimator import calibration
    from plugins.estimator.gradient_models import MODELS, WEIGHTS_DIR

    if model not in MODELS:
        _fail(f"unknown gradient model {model!r}; known: {sorted(MODELS)}")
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
            presses, background, seed, steps, log=out.print, height_weight=height_weight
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
    path = output or WEIGHTS_DIR / f"{model}.npz"
    trained.save(path)
    out.print(f"training L1 {mae:.4f} px/px; wrote {path} ({path.stat().st_size / 1024:.0f} kB)")
