"""``cell bench``: the seeded benchmarks (estimation, reconstruction, insertion, logs,
faults, fuzz, soak); argument checks and printing only, the work is in :mod:`bench`."""

from __future__ import annotations

import contextlib
import functools
import json
import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from cell.cli.app import (
    ADDRESS_OPTION,
    CELL_HELP,
    EXECUTOR_OPTION,
    WORKERS_OPTION,
    _executor,
    _fail,
    bench_app,
    err,
    out,
    progress_bar,
)
from cell.cli.textout import show
from cell.errors import CellError
from cell.locate import shipped


def _bench_recipes(connector: list[str], recipe: list[str]):
    from cell.locate import available
    from cell.recipe import load_recipe
    from cell.runner import resolve_recipe

    if "all" in connector:
        connector = [c for c in connector if c != "all"] + available("connectors")
    try:
        paths = [resolve_recipe(c) for c in [*connector, *recipe]]
        return paths, [load_recipe(p) for p in paths]
    except CellError as exc:
        _fail(str(exc))


def _bench_reports(tables: dict, out_dir: Path | None, stem: str, json_out: bool,
                   extra: dict) -> None:  # fmt: skip
    """Several tables of one command: printed (or written as ``<stem>-<name>``) one after
    another, or with ``json_out`` one JSON document holding each under its name."""
    if not json_out:
        for name, t in tables.items():
            _bench_report(t, out_dir, f"{stem}-{name}" if name != stem else stem, False, extra)
        return
    from bench.evaluation import write_outputs
    from cell import __version__

    if out_dir:
        for name, t in tables.items():
            write_outputs(t, out_dir, f"{stem}-{name}" if name != stem else stem)
    doc = {"software": f"touch2insert {__version__}", **extra,
           **{name: t.as_json() for name, t in tables.items()}}  # fmt: skip
    sys.stdout.write(json.dumps(doc, indent=2, default=str) + "\n")


def _bench_report(table, out_dir: Path | None, stem: str, json_out: bool, extra: dict) -> None:
    from bench.evaluation import fmt, write_outputs
    from cell import __version__

    written = write_outputs(table, out_dir, stem) if out_dir else []
    if json_out:
        doc = {"software": f"touch2insert {__version__}", **extra, **table.as_json()}
        sys.stdout.write(json.dumps(doc, indent=2, default=str) + "\n")
        return

    t = Table(*table.columns, title=table.title)
    for row in table.rows:
        t.add_row(*(escape(fmt(row.get(c))) for c in table.columns))
    show(out, t)
    for n in table.notes:
        out.print(f"note: {n}")
    for p in written:
        out.print(f"wrote {p}")


def _datasets(recipes, poses: int, seed: int, pose_set: str = "grid"):
    """Each recipe's dataset of ``poses`` poses of ``pose_set`` (``bench.datasets.POSE_SETS``;
    the grid's subset is the same for every seed, the others are drawn from ``seed``)."""
    from bench.datasets import POSE_SETS, touch_dataset

    chosen = POSE_SETS[pose_set](seed, poses)
    datasets = []
    with progress_bar("touch frames (rendered, or read from the cache)") as progress:
        task = progress.add_task("render", total=len(recipes) * len(chosen))
        for k, r in enumerate(recipes):
            done = k * len(chosen)
            datasets.append(
                touch_dataset(
                    r, chosen, seed, lambda i, d=done: progress.update(task, completed=d + i)
                )
            )
    return datasets


CONNECTOR_OPTION = typer.Option(
    ["usb_c", "lightning", "audio_jack"],
    help="connector names (./recipes/connectors, then shipped; repeatable); all: every one",
)
RECIPE_OPTION = typer.Option(
    [], help="extra recipes to benchmark, files or names (repeatable)", show_default=False
)

ESTIMATION_METHODS = ("touch2insert", "touch2insert+retouch", "gt-height", "w/o-preprocess",
                      "feature-match")  # fmt: skip


@bench_app.command("estimation")
def bench_estimation(
    connector: list[str] = CONNECTOR_OPTION,
    recipe: list[str] = RECIPE_OPTION,
    poses: int = typer.Option(
        512, min=1, max=512, help="poses: of the paper's 512-pose grid, or drawn (--pose-set)"
    ),
    seed: int = typer.Option(
        1000,
        help="sensor-noise seed of the dataset, and of the poses of a development --pose-set "
        "(the grid with seed 1000 is for measuring: never tune on it)",
    ),
    pose_set: str = typer.Option(
        "grid",
        help="grid: the paper's; random: Δx, Δy ~ U(−4, 4) mm, Δθ ~ U(0, 360)°; edge: |Δx|, "
        "|Δy| ~ U(3, 4) mm (openings run off the view); inner: Δx, Δy ~ U(−2.5, 2.5) mm, Δθ a "
        "multiple of 45° (openings in view, lattice-aligned turns); edge-lattice: one or both "
        "of |Δx|, |Δy| ~ U(3, 4) mm, Δθ a multiple of 45° (a deciding feature beyond the view). "
        "random, edge, inner and edge-lattice are development sets, drawn from --seed, for "
        "choosing parameters (e.g. --pose-set random --seed 77 --poses 48)",
    ),
    method: list[str] = typer.Option(
        list(ESTIMATION_METHODS),
        help="methods (touch2insert runs once per --model); touch2insert+retouch is the cell's "
        "way: an opening cut by the view is touched again, centred on the estimate",
    ),
    model: list[str] = typer.Option(["cnn", "mlp", "lut"], help="gradient models for touch2insert"),
    precision: str = typer.Option(
        "float32",
        help="touch2insert's arithmetic (the estimator's precision param): float32, or bfloat16 "
        "(cnn only; its rows are named touch2insert[cnn,bfloat16])",
    ),
    out_dir: Path | None = typer.Option(None, "--out", help="write Markdown, CSV and figures"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
    sweep: bool = typer.Option(
        False,
        "--sweep",
        help="instead: error against noise, illumination drift, press depth, hole off view",
    ),
    per_pose: bool = typer.Option(
        False,
        "--per-pose",
        help="also write every estimate as a row of estimation-poses.csv in --out (pose, "
        "errors, confidence, why the cell would touch again, whether it may insert)",
    ),
    executor: str = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    workers: int | None = WORKERS_OPTION,
) -> None:
    """Paper Table I: pose error over the 512-pose grid (Δx, Δy ∈ ±{1..4} mm, Δθ every 45°),
    or over a seeded development pose set."""
    if per_pose and (out_dir is None or sweep):
        _fail("--per-pose writes estimation-poses.csv into --out, for the estimation table "
              "(not --sweep): give --out")  # fmt: skip
    _check_methods(method)
    _check_estimator_settings(model, precision, sweep)
    _check_pose_set(pose_set, sweep)
    if sweep:
        from bench.evaluation import reliability_table
        from bench.sweep import sweep_figure, sweep_table

        _, recipes = _bench_recipes(connector, recipe)
        with (
            _bar("sweep", 20 * len(recipes)) as advance,
            _executor(executor, address, workers) as runner,
        ):
            by_case: dict = {}
            table, series = sweep_table(recipes, seed, model[0], advance, runner, by_case)
        if out_dir is not None:
            clearances = {r.name: r.clearance_mm() for r in recipes}
            err.print(f"wrote {sweep_figure(series, out_dir, clearances)}")
        tables = {"sweep": table, "reliability": reliability_table(by_case)}
        _bench_reports(tables, out_dir, "sweep", json_out, {"seed": seed})
        return
    from bench.evaluation import estimation_figures, estimation_table

    _, recipes = _bench_recipes(connector, recipe)
    datasets = _datasets(recipes, poses, seed, pose_set)
    count = len(datasets[0].poses)
    title = (
        f"Estimation (paper Table I): {count} poses, seed {seed}"
        if pose_set == "grid"
        else f"Estimation on development poses ({pose_set}, seed {seed}): {count} poses"
    )
    with _executor(executor, address, workers) as runner:
        table, results = estimation_table(datasets, method, model, precision, title, _bar,
                                          runner)  # fmt: skip
    if runner.name != "local":
        table.notes.append(f"estimates run as {runner.name} tasks ({runner.cpus} CPUs)")
    if per_pose and out_dir is not None:
        from bench.evaluation import write_pose_errors

        err.print(f"wrote {write_pose_errors(out_dir / 'estimation-poses.csv', datasets, results)}")
    meta = {"seed": seed, "poses": poses, "pose_set": pose_set}
    # the table first: the figures' pass re-runs the CNN over every pose, and a run stopped
    # during it keeps what it measured
    _bench_report(table, out_dir, "estimation", json_out, meta)
    if out_dir is not None:
        from bench.evaluation import add_reference_errors

        lacking = sum(("touch2insert[cnn]", d.recipe.name) not in results for d in datasets)
        with _bar("the shipped CNN, for the histograms", lacking * count) as advance:
            add_reference_errors(datasets, results, advance)
        for p in estimation_figures(out_dir, datasets, results, model[0], precision):
            err.print(f"wrote {p}")


@contextlib.contextmanager
def _bar(label: str, total: int):
    """A progress bar of ``total`` steps; yields the callable that advances it by one."""
    with progress_bar(label) as progress:
        task = progress.add_task("work", total=total)
        yield functools.partial(progress.advance, task)


def _check_methods(methods: list[str]) -> None:
    """Exit with a clear message unless every method is one the estimation table knows."""
    unknown = [m for m in methods if m not in ESTIMATION_METHODS]
    if unknown:
        _fail(f"--method {unknown[0]!r} is not a method; known: {', '.join(ESTIMATION_METHODS)}")


def _check_pose_set(pose_set: str, sweep: bool) -> None:
    """Exit with a clear message unless ``pose_set`` is a known set the command can use."""
    from bench.datasets import POSE_SETS

    if pose_set not in POSE_SETS:
        _fail(f"--pose-set must be one of {list(POSE_SETS)}, got {pose_set!r}")
    if sweep and pose_set != "grid":
        _fail("--pose-set is for the estimation table; --sweep draws its own poses")


def _check_estimator_settings(models: list[str], precision: str, sweep: bool) -> None:
    """Exit with a clear message unless the touch2insert estimator takes each ``--model`` in
    ``--precision`` (its own params model decides, as for a cell config)."""
    from cell.params import params_problems
    from plugins.estimator.settings import Touch2InsertParams

    if sweep and precision != "float32":
        _fail("--sweep runs in float32 only; drop --precision")
    for m in models or ["cnn"]:
        settings = {"gradient_model": m, "precision": precision}
        problems = params_problems(Touch2InsertParams, settings)
        if problems:
            _fail(f"--model {m} --precision {precision}: {problems[0]}")


@bench_app.command("reconstruction")
def bench_reconstruction(
    connector: list[str] = CONNECTOR_OPTION,
    recipe: list[str] = RECIPE_OPTION,
    poses: int = typer.Option(16, min=1, max=512, help="hole frames per connector (grid)"),
    seed: int = typer.Option(1000, help="sensor-noise seed of the dataset"),
    model: list[str] = typer.Option(["lut", "mlp", "cnn"], help="gradient models to compare"),
    out_dir: Path | None = typer.Option(None, "--out", help="write Markdown and CSV"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
    executor: str = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    workers: int | None = WORKERS_OPTION,
) -> None:
    """Paper Table III: gradient MAE against the rendered ground truth, peg and hole (with
    --executor ray, chunks of frames as Ray tasks: the same table)."""
    from bench.evaluation import reconstruction_table

    try:
        from plugins.estimator.gradient_models import load_model

        for m in model:
            load_model(m)
    except CellError as exc:
        _fail(str(exc))
    _, recipes = _bench_recipes(connector, recipe)
    datasets = _datasets(recipes, poses, seed)
    total = sum(len(d.poses) + 1 for d in datasets)
    with _bar("reconstruction", total) as advance, _executor(executor, address, workers) as runner:
        table = reconstruction_table(datasets, model, advance, runner)
    _bench_report(table, out_dir, "reconstruction", json_out, {"seed": seed, "poses": poses})


@bench_app.command("executors")
def bench_executors(
    connector: list[str] = CONNECTOR_OPTION,
    recipe: list[str] = RECIPE_OPTION,
    poses: int = typer.Option(512, min=1, max=512, help="poses of the paper's grid"),
    seed: int = typer.Option(1000, help="sensor-noise seed of the dataset"),
    method: list[str] = typer.Option(["touch2insert"], help="estimation methods"),
    model: list[str] = typer.Option(["cnn"], help="gradient models for touch2insert"),
    workers: list[int] = typer.Option(
        [1, 2], "--workers", min=1, help="Ray worker counts to try (a local instance each)"
    ),
    address: str | None = typer.Option(
        None, "--address", help="instead of local instances: the Ray cluster at this address"
    ),
    repeats: int = typer.Option(1, min=1, help="runs per executor (the median is reported)"),
    out_dir: Path | None = typer.Option(None, "--out", help="write Markdown and CSV"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
) -> None:
    """The estimation table here and on Ray with each worker count: wall time, speed-up,
    and whether the table is the local one digit for digit (bench/executors.py)."""
    from bench.executors import executor_scaling

    _check_methods(method)
    _check_estimator_settings(model, "float32", False)
    _, recipes = _bench_recipes(connector, recipe)
    datasets = _datasets(recipes, poses, seed)
    try:
        table = executor_scaling(datasets, method, model, workers, address, repeats,
                                 lambda what: err.print(f"running: {what}"))  # fmt: skip
    except ImportError as exc:
        _fail(f"bench executors needs ray installed ({exc})")
    _bench_report(table, out_dir, "executors", json_out, {"seed": seed, "poses": poses})


@bench_app.command("sensor")
def bench_sensor(
    connector: list[str] = CONNECTOR_OPTION,
    recipe: list[str] = RECIPE_OPTION,
    poses: int = typer.Option(64, min=1, max=512, help="poses of the paper's grid per connector"),
    seed: int = typer.Option(1000, help="sensor-noise seed of the touch datasets"),
    presses: int = typer.Option(50, min=5, help="ball presses of the other sensor"),
    press_seed: int = typer.Option(0, help="seed of the presses, the split and the training"),
    model: list[str] = typer.Option(["mlp", "lut"], help="models to calibrate (lut, mlp)"),
    work: Path = typer.Option(
        Path("logs/bench-sensor"), help="where the presses (SDK layout) and the weights go"
    ),
    out_dir: Path | None = typer.Option(None, "--out", help="write Markdown and CSV"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document per table"),
) -> None:
    """Another sensor (bench/other_sensor.py): calibrate it from its own ball presses
    (cell calibrate --from's pipeline), then Table I on its touches with the shipped models
    (the domain gate should refuse) and with the calibration."""
    from bench.evaluation import reliability_table
    from bench.sensor_transfer import calibrations, estimation_rows

    bad = [m for m in model if m not in ("lut", "mlp")]
    if bad:
        _fail(f"--model {bad[0]!r}: ball presses calibrate lut or mlp")
    _, recipes = _bench_recipes(connector, recipe)
    folder = work / f"presses-{presses}-seed-{press_seed}"
    try:
        calib, weights = calibrations(folder, model, presses, press_seed, work, err.print)
    except CellError as exc:
        _fail(str(exc))
    datasets = _datasets(recipes, poses, seed)
    by_case: dict = {}
    with _bar("estimates", len(datasets) * poses * 3 * len(model)) as advance:
        table = estimation_rows(datasets, model, weights, advance, by_case)
    reliability = reliability_table(by_case)
    meta = {"seed": seed, "poses": poses, "presses": presses}
    tables = {"calibration": calib, "estimation": table, "reliability": reliability}
    _bench_reports(tables, out_dir, "sensor", json_out, meta)


@bench_app.command("insertion")
def bench_insertion(
    connector: list[str] = CONNECTOR_OPTION,
    recipe: list[str] = RECIPE_OPTION,
    cycles: int = typer.Option(100, min=1, help="cycles per connector and estimator"),
    seed: int = typer.Option(0, help="seed of the hole perturbations"),
    estimator: list[str] = typer.Option(["touch2insert", "oracle"], help="estimators"),
    cell: str = typer.Option("sim", help=CELL_HELP),
    log_dir: Path = typer.Option(Path("logs/bench-insertion"), help="where the run logs go"),
    out_dir: Path | None = typer.Option(None, "--out", help="write Markdown and CSV"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
    executor: str = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    workers: int | None = WORKERS_OPTION,
) -> None:
    """Paper Table II: insertion success and failure causes on the simulated cell (with
    --executor ray, the cycles as Ray tasks: the same table)."""
    from bench.evaluation import insertion_table

    paths, _ = _bench_recipes(connector, recipe)
    total = len(paths) * len(estimator) * cycles
    with progress_bar("insertion") as progress:
        task = progress.add_task("cycles", total=total)
        try:
            with _executor(executor, address, workers) as runner:
                table = insertion_table(paths, cell, estimator, cycles, seed, log_dir,
                                        lambda: progress.advance(task), runner)  # fmt: skip
        except CellError as exc:
            _fail(str(exc))
    _bench_report(table, out_dir, "insertion", json_out, {"seed": seed, "cycles": cycles})


@bench_app.command("logs")
def bench_logs(
    runs: int = typer.Option(1000, min=1, help="generated runs in the index"),
    repeats: int = typer.Option(5, min=1, help="timed repetitions per query"),
    seed: int = typer.Option(0),
    cells: int = typer.Option(
        1,
        min=1,
        help="more than 1: a fleet's index across this many cells' folders, "
        "exported to Parquet and queried with DuckDB (bench/fleet.py)",  # fmt: skip
    ),
    out_dir: Path | None = typer.Option(None, "--out", help="write the fleet table here"),
    json_out: bool = typer.Option(False, "--json", help="print the fleet table as JSON"),
) -> None:
    """Time `cell logs ls` (a fresh process each time) over a generated index; with
    --cells N, the fleet export and its named queries over the runs spread across N cells."""
    import statistics
    import tempfile

    from bench.logs import generate_index, time_command

    if cells > 1:
        from bench.fleet import bench_fleet

        with tempfile.TemporaryDirectory() as tmp:
            table = bench_fleet(Path(tmp), runs, cells, repeats, seed)
        _bench_report(table, out_dir, "fleet", json_out, {"runs": runs, "cells": cells})
        return

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        generate_index(d, runs, seed)
        base = [sys.executable, "-m", "cell.cli", "logs", "ls", "--log-dir", str(d)]
        t = Table(
            "query",
            "runs",
            "median (s)",
            "max (s)",
            title=f"cell logs ls over {runs} generated runs, {repeats} repeats",
        )
        for label, extra in (
            ("ls", []),
            ("ls --failed", ["--failed"]),
            (
                "ls --recipe usb_c --since 2026-01-05",
                ["--recipe", "usb_c", "--since", "2026-01-05"],
            ),
        ):
            times = time_command(base + extra, repeats)
            t.add_row(label, str(runs), f"{statistics.median(times):.3f}", f"{max(times):.3f}")
        show(out, t)


@bench_app.command("faults")
def bench_faults(
    recipe: str = typer.Option("usb_c", help="connector recipe file or name"),
    fault: list[str] = typer.Option(None, help="only these faults (repeat); default all"),
    state: list[str] = typer.Option(None, help="only these working states (repeat)"),
    seed: int = typer.Option(0),
    log_dir: Path | None = typer.Option(None, help="keep the cycles' logs here"),
    json_out: bool = typer.Option(False, "--json", help="one JSON object per entry"),
    clock: str = typer.Option(
        "wall", help="loopback stop latency clock: wall, or cpu (the cycle thread's own work)"
    ),
) -> None:
    """The fault matrix: each fault injected as the cycle enters each working state, on the
    simulated cell and on the loopback cell (real protocols). Per entry: where it was met,
    its kind, the stop latency against the control period, whether the log is complete and
    the next cycle succeeded once the device was back. Exit 1 if any entry falls short."""
    import tempfile

    from bench.faults import faults, run_matrix
    from cell.runner import resolve_recipe
    from cell.sequence import WORK_STATES

    known = [f.name for f in faults()]
    for name in fault or []:
        if name not in known:
            _fail(f"--fault {name!r} is not one of {known}")
    for name in state or []:
        if name not in WORK_STATES:
            _fail(f"--state {name!r} is not one of {WORK_STATES}")
    if clock not in ("wall", "cpu"):
        _fail(f"--clock must be wall or cpu, not {clock!r}")
    path = resolve_recipe(recipe)
    if not path.is_file():
        _fail(f"no recipe {recipe!r} ({path} does not exist)")
    with tempfile.TemporaryDirectory() as tmp:
        entries = run_matrix(
            path,
            shipped("sim", "cells"),
            shipped("melfa_rv4frl_loopback", "cells"),
            log_dir or Path(tmp),
            seed,
            fault or None,
            state or None,
            progress=(lambda e: print(json.dumps(e.as_json()), flush=True)) if json_out else None,
            clock=clock,
        )
    bad = [e for e in entries if not e.verdict.startswith("ok")]
    if not json_out:
        title = f"fault matrix, {path.stem}, seed {seed}"
        t = Table("fault", "state", "met in", "kind", "stop (ms)", "wall (ms)", "period (ms)",
                  "log", "next", "verdict", title=title)  # fmt: skip
        for e in entries:
            stop = "" if e.latency_ms is None else f"{e.latency_ms:.2f} {e.clock}"
            wall = "" if e.wall_ms is None else f"{e.wall_ms:.2f}"
            period = "" if e.period_ms is None else f"{e.period_ms:.1f}"
            t.add_row(e.fault, e.state, e.detected_in or "-", e.kind or "-", stop, wall, period,
                      "complete" if e.log_complete else "INCOMPLETE",
                      "ok" if e.next_ok else "FAILED", e.verdict)  # fmt: skip
        show(out, t)
        out.print(f"{len(entries) - len(bad)}/{len(entries)} entries ok")
    raise typer.Exit(1 if bad else 0)


@bench_app.command("fuzz")
def bench_fuzz(
    inputs: int = typer.Option(2000, min=1, help="inputs per target"),
    seed: int = typer.Option(0),
) -> None:
    """Seeded fuzzing of recipes, cell configs, run logs, the log index and device replies:
    per target the inputs tried and what went wrong (tracebacks, absurd input accepted,
    damaged logs not refused, valid index lines lost). Exit 1 if anything did."""
    from bench.fuzz_all import fuzz_every_target

    rows = fuzz_every_target(inputs, seed)
    t = Table("target", "inputs", "problems", "first problem", title=f"fuzzing, seed {seed}")
    for name, n, bad, first in rows:
        t.add_row(name, str(n), str(bad), first[:80])
    show(out, t)
    raise typer.Exit(1 if any(bad for _, _, bad, _ in rows) else 0)


@bench_app.command("soak")
def bench_soak(
    cycles: int = typer.Option(1000, min=1, help="cycles to run"),
    recipe: str = typer.Option("usb_c", help="connector recipe file or name"),
    seed: int = typer.Option(0),
    estimator: str | None = typer.Option(None, help="estimator plugin (default: the cell's)"),
    log_dir: Path | None = typer.Option(None, help="keep the logs here (default: a temp dir)"),
) -> None:
    """Run many cycles on the simulated cell in one process: success count, and the resident
    memory at the start, every 10 % and at the end (a leak shows as a rising line)."""
    import resource
    import tempfile

    from cell.runner import Runner, resolve_recipe

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20

    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(resolve_recipe(recipe), "sim", seed, estimator,
                        log_dir or Path(tmp))  # fmt: skip
        marks = [("start", 0, rss_mb())]
        ok = 0
        try:
            for i, res in enumerate(runner.run(cycles), 1):
                ok += res.outcome == "success"
                if i % max(1, cycles // 10) == 0 or i == cycles:
                    marks.append((f"cycle {i}", ok, rss_mb()))
        finally:
            runner.close()
    t = Table("after", "successes", "resident memory (MB)", title=f"soak: {cycles} cycles")
    for label, n, mb in marks:
        t.add_row(label, str(n), f"{mb:.0f}")
    show(out, t)
    out.print(f"success {ok}/{cycles}; memory {marks[0][2]:.0f} -> {marks[-1][2]:.0f} MB")
    raise typer.Exit(0 if ok == cycles else 1)


@bench_app.command("serve")
def bench_serve(
    parts: int = typer.Option(50, min=2, help="parts in the served job (and cell run cycles)"),
    rounds: int = typer.Option(20, min=1, help="rounds of Reset, Abort, Clear for latency"),
    recipe: str = typer.Option("usb_c", help="connector recipe name"),
    seed: int = typer.Option(0),
    cell: str = typer.Option("sim", help=CELL_HELP),
    page: bool = typer.Option(
        True,
        "--page/--no-page",
        help="also run the job with the operator's page open in headless Chromium (needs chromium)",
    ),
    repeats: int = typer.Option(
        3, min=1, help="alternating pairs of runs without and with the page (medians reported)"
    ),
    out_dir: Path | None = typer.Option(None, "--out", help="write the table here (md, csv)"),
    json_out: bool = typer.Option(False, "--json", help="print the table as JSON"),
) -> None:
    """What serving over OPC UA costs: command-to-state latency (median, p95), parts per
    minute under cell serve against cell run (same recipe and seed), the same with the
    operator's page open, and the server's memory after the first and the last part (a leak
    shows as growth)."""
    from bench.serve import bench_serve as run_bench

    table = run_bench(recipe, parts, rounds, seed, cell, page, repeats)
    _bench_report(table, out_dir, "serve", json_out, {"parts": parts, "seed": seed})
