"""The ``cell`` command: run cycles, check recipes, list plugins, draw the machine, calibrate."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cell import registry
from cell.errors import CellError, RecipeError
from cell.recipe import json_schemas, load_any

app = typer.Typer(
    help="touch2insert cell controller: insert connectors by touch.",
    no_args_is_help=True,
    add_completion=False,
)
recipes_app = typer.Typer(help="Check connector recipes and cell configs.", no_args_is_help=True)
plugins_app = typer.Typer(help="Inspect installed plugins.", no_args_is_help=True)
app.add_typer(recipes_app, name="recipes")
app.add_typer(plugins_app, name="plugins")
err = Console(stderr=True, soft_wrap=True)
# tables must not be cut when stdout is a file or a pipe
out = Console() if sys.stdout.isatty() else Console(width=200)


def _fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    raise typer.Exit(code)


@app.command()
def run(
    recipe: str = typer.Argument(
        ..., help="connector recipe file, or a name in recipes/connectors"
    ),
    cell: Path = typer.Option(Path("recipes/cells/sim.yaml"), help="cell config (plugins, frames)"),
    cycles: int = typer.Option(1, min=1, help="number of insertion attempts"),
    seed: int = typer.Option(0, help="seed of the simulated world and sensor noise"),
    estimator: str | None = typer.Option(None, help="estimator plugin name (overrides the cell's)"),
    log_dir: Path = typer.Option(Path("logs"), help="folder for the per-cycle MCAP logs"),
    json_lines: bool = typer.Option(False, "--json", help="print one JSON object per cycle"),
    live: bool = typer.Option(False, "--live", help="also stream to the Foxglove app (WebSocket)"),
    live_host: str = typer.Option("127.0.0.1", help="live view address"),
    live_port: int = typer.Option(8765, help="live view port (0 picks a free one)"),
) -> None:
    """Run insertion cycles; one line per cycle, then a summary. Exit 1 if any cycle failed."""
    from cell.runner import Runner, resolve_recipe, summarize

    stop = {"requested": False}

    def on_sigint(signum, frame):  # first Ctrl-C: e-stop the cycle into the safe state
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        err.print("[yellow]e-stop requested: finishing in the safe state[/]")

    signal.signal(signal.SIGINT, on_sigint)
    try:
        runner = Runner(
            resolve_recipe(recipe),
            cell,
            seed,
            estimator,
            log_dir,
            estop_requested=lambda: stop["requested"],
            live=(live_host, live_port) if live else None,
        )
    except CellError as exc:
        _fail(str(exc))
    results = []
    label = runner.cell.estimator.plugin + (
        " (ORACLE: simulator ground truth)" if getattr(runner.estimator, "is_oracle", False) else ""
    )
    if not json_lines:
        out.print(
            f"[bold]{runner.recipe.name}[/] on cell [bold]{runner.cell.name}[/], "
            f"estimator {label}, seed {seed}, {cycles} cycle(s)"
        )
    progress = Progress(
        TextColumn("cycles"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=json_lines or cycles == 1,
    )
    with progress:
        task = progress.add_task("cycles", total=cycles)
        for res in runner.run(cycles):
            results.append(res)
            if json_lines:
                print(json.dumps(res.as_json()), flush=True)
            else:
                e = res.error
                err_txt = f"err {e['trans_mm']:.3f} mm {e['rot_deg']:.2f}°" if e else "err n/a"
                colour = "green" if res.outcome == "success" else "red"
                out.print(
                    f"cycle {res.cycle:3d}  [{colour}]{res.outcome:7s}[/]  {err_txt:24s} "
                    f"cycle {res.cycle_s:5.2f} s  {res.cause if res.outcome != 'success' else ''}",
                    highlight=False,
                    soft_wrap=True,
                )
            progress.advance(task)
            if stop["requested"]:
                break
    runner.close()
    s = summarize(results)
    if not json_lines:
        t = Table(title="summary", show_header=False)
        t.add_row("success", f"{s['success']}/{s['cycles']} ({100 * s['success_rate']:.1f} %)")
        if s["mean_trans_mm"] is not None:
            t.add_row(
                "translation error",
                f"mean {s['mean_trans_mm']:.3f} mm, worst {s['max_trans_mm']:.3f} mm",
            )
            t.add_row(
                "rotation error", f"mean {s['mean_rot_deg']:.2f}°, worst {s['max_rot_deg']:.2f}°"
            )
        if s["median_estimate_s"] is not None:
            t.add_row("median estimate time", f"{s['median_estimate_s']:.3f} s")
        t.add_row("median cycle time", f"{s['median_cycle_s']:.2f} s (wall)")
        for cause, n in s["failure_causes"].items():
            t.add_row("failure", f"{n} × {cause}")
        t.add_row("logs", str(log_dir))
        out.print(t)
    raise typer.Exit(0 if s["success"] == s["cycles"] else 1)


@recipes_app.command("validate")
def recipes_validate(
    paths: list[Path] = typer.Argument(..., help="recipe or cell YAML files"),
) -> None:
    """Validate files; prints OK or every error with file, field path and expectation."""
    bad = 0
    for p in paths:
        try:
            obj = load_any(p)
        except RecipeError as exc:
            bad += 1
            err.print(str(exc), highlight=False, markup=False)
            continue
        extra = f" (clearance {obj.clearance_mm():.3f} mm)" if hasattr(obj, "clearance_mm") else ""
        out.print(f"OK {p}: {type(obj).__name__} {obj.name!r}{extra}", highlight=False)
    raise typer.Exit(1 if bad else 0)


@recipes_app.command("schema")
def recipes_schema() -> None:
    """Print the JSON Schemas of connector recipes and cell configs."""
    print(json.dumps(json_schemas(), indent=2))


@plugins_app.command("list")
def plugins_list() -> None:
    """Show every plugin found through entry points, with its origin."""
    t = Table("role", "name", "target", "from")
    for info in registry.available():
        t.add_row(info.role, info.name, info.target, f"{info.distribution} {info.version}")
    out.print(t)


@app.command()
def machine(
    diagram: bool = typer.Option(False, "--diagram", help="write the state diagram (mermaid)"),
    output: Path | None = typer.Option(None, help="file to write (default: stdout)"),
) -> None:
    """Describe the cycle's state machine."""
    from cell.sequence import STATES, mermaid_diagram

    if not diagram:
        out.print("states: " + ", ".join(STATES))
        return
    text = mermaid_diagram()
    if output:
        output.write_text(text)
        out.print(f"wrote {output}")
    else:
        sys.stdout.write(text)


@app.command()
def calibrate(
    model: str = typer.Option("mlp", help="gradient model to train"),
    frames: int = typer.Option(50, min=5, help="number of simulated 4 mm sphere presses"),
    seed: int = typer.Option(0, help="seed of press positions, depths and noise"),
    epochs: int = typer.Option(40, min=1),
    output: Path | None = typer.Option(None, help="weights file (default: the shipped one)"),
) -> None:
    """Retrain a gradient model from scratch on simulated sphere presses (never on connectors)."""
    import numpy as np

    from plugins.estimator import calibration
    from plugins.estimator.gradient_models import WEIGHTS_DIR

    if model != "mlp":
        _fail(f"calibration of {model!r} is not implemented yet (only 'mlp')")
    with Progress(
        TextColumn("rendering presses"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
    ) as progress:
        task = progress.add_task("render", total=frames)
        data, background = calibration.sphere_presses(
            frames, seed, progress=lambda i: progress.update(task, completed=i)
        )
    det = [
        np.hypot(
            f.detected_center_px[0] - f.true_center_px[0],
            f.detected_center_px[1] - f.true_center_px[1],
        )
        for f in data
    ]
    out.print(
        f"OpenCV contact-circle detection vs. annotation: median {np.nanmedian(det):.1f} px "
        f"(labels use the annotation)"
    )
    trained, mae = calibration.train_mlp(data, background, seed, epochs, log=out.print)
    path = output or WEIGHTS_DIR / f"{model}.npz"
    trained.save(path)
    out.print(f"training L1 {mae:.4f} px/px; wrote {path} ({path.stat().st_size / 1024:.0f} kB)")


bench_app = typer.Typer(help="Seeded benchmarks on the simulated cell.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@bench_app.command("estimation")
def bench_estimation(
    connector: list[str] = typer.Option(
        ["usb_c", "lightning", "audio_jack"], help="recipe names or files (repeatable)"
    ),
    poses: int = typer.Option(64, min=1, help="seeded poses per connector"),
    seed: int = typer.Option(1000, help="dataset seed (not a tuning seed)"),
    estimator: str = typer.Option("touch2insert", help="estimator plugin"),
    cell: Path = typer.Option(Path("recipes/cells/sim.yaml"), help="cell config (sensor plugin)"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON document"),
) -> None:
    """Estimation error on seeded poses (Δx, Δy ~ U(−4, 4) mm, Δθ ~ U(0, 360)°)."""
    from cell.bench import estimation_benchmark, summarize_errors
    from cell.recipe import load_cell, load_recipe
    from cell.runner import resolve_recipe

    try:
        cell_cfg = load_cell(cell)
        recipes = [load_recipe(resolve_recipe(c)) for c in connector]
    except CellError as exc:
        _fail(str(exc))
    rows = {}
    for recipe in recipes:
        with Progress(
            TextColumn(recipe.name),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err,
            transient=True,
        ) as progress:
            task = progress.add_task(recipe.name, total=poses)
            res = estimation_benchmark(
                recipe,
                cell_cfg,
                estimator,
                poses,
                seed,
                progress=lambda i, task=task: progress.update(task, completed=i),
            )
        rows[recipe.name] = summarize_errors(res)
    if json_out:
        from cell import __version__

        print(
            json.dumps(
                {
                    "seed": seed,
                    "poses": poses,
                    "estimator": estimator,
                    "software": __version__,
                    "results": rows,
                },
                indent=2,
            )
        )
        return
    t = Table(
        "connector",
        "poses",
        "failed",
        "trans mean",
        "trans std",
        "trans p95",
        "trans max",
        "rot mean",
        "rot p95",
        "rot max",
        "est. median",
        "est. p95",
        title=f"estimation, {estimator}, seed {seed} (mm, degrees, seconds)",
    )
    for name, r in rows.items():
        t.add_row(
            name,
            str(r["poses"]),
            str(r["failed"]),
            *(
                f"{r[k]:.3f}"
                for k in ("trans_mm_mean", "trans_mm_std", "trans_mm_p95", "trans_mm_max")
            ),
            *(f"{r[k]:.2f}" for k in ("rot_deg_mean", "rot_deg_p95", "rot_deg_max")),
            f"{r['estimate_s_median']:.3f}",
            f"{r['estimate_s_p95']:.3f}",
        )
    out.print(t)


@bench_app.command("logs")
def bench_logs(
    runs: int = typer.Option(1000, min=1, help="generated runs in the index"),
    repeats: int = typer.Option(5, min=1, help="timed repetitions per query"),
    seed: int = typer.Option(0),
) -> None:
    """Time `cell logs ls` (a fresh process each time) over a generated index."""
    import statistics
    import tempfile

    from cell.bench import generate_index, time_command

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
        out.print(t)


logs_app = typer.Typer(help="List, summarise, verify and repair run logs.", no_args_is_help=True)
app.add_typer(logs_app, name="logs")


@app.command()
def doctor(
    cell: Path = typer.Option(..., "--cell", help="cell config to check"),
    recipe: str = typer.Option(
        "usb_c", help="recipe the plugins are built with (a name or a .yaml path)"
    ),
    json_out: bool = typer.Option(False, "--json", help="print the reports as JSON"),
) -> None:
    """Connect every device of a cell and print what answered: versions, rates, faults.

    Exit 0 when every plugin answered, 1 when any is down, 2 for a bad config. A loopback
    cell config starts its device simulators first. Check this before the first cycle.
    """
    from cell.doctor import check_cell
    from cell.runner import resolve_recipe

    try:
        reports = check_cell(cell, resolve_recipe(recipe))
    except CellError as exc:
        _fail(str(exc))
    if json_out:
        sys.stdout.write(json.dumps([r.__dict__ for r in reports], indent=2, default=str) + "\n")
    else:
        t = Table("role", "plugin", "status", "details", title=f"cell doctor: {cell}")
        for r in reports:
            status = "[green]OK[/]" if r.ok else "[bold red]DOWN[/]"
            details = "\n".join(f"{k}: {v}" for k, v in r.details.items())
            t.add_row(r.role, f"{r.plugin} ({r.version})", status, details)
        out.print(t)
    if not all(r.ok for r in reports):
        raise typer.Exit(1)


@app.command()
def audit(
    log: Path = typer.Argument(..., help="a run log (.mcap, or an interrupted .mcap.part)"),
    json_out: bool = typer.Option(False, "--json", help="print the audit as one JSON document"),
    report: Path | None = typer.Option(None, help="also write an HTML report and PNGs here"),
) -> None:
    """What happened in a cycle and why.

    Exit 0 success, 1 failed cycle, 2 unreadable or tampered log.
    """
    from cell import logindex
    from cell.audit import audit_log
    from cell.errors import LogError

    try:
        result = audit_log(log)
        entry = logindex.entry_for(log)
        if entry is not None and entry.get("sha256") != logindex.file_sha256(log):
            raise LogError(f"{log}: tampered: its SHA-256 differs from the index entry")
        if report is not None:
            from cell.report import write_report

            html_path = write_report(log, report)
            err.print(f"report: {html_path}", highlight=False)
    except LogError as exc:
        _fail(str(exc))
    if json_out:
        print(json.dumps(result.as_json(), indent=2))
        raise typer.Exit(result.exit_code)
    colour = {"success": "green", "failed": "red"}.get(result.outcome, "yellow")
    out.print(
        f"[bold]{result.run_id}[/]  recipe {result.recipe}  seed {result.seed}  "
        f"[{colour}]{result.outcome.upper()}[/]"
        + ("" if result.complete else "  (interrupted log)")
    )
    t = Table("state", "entered (s)", "duration (s)", "via")
    for span in result.states:
        dur = "" if span.duration_s is None else f"{span.duration_s:.2f}"
        t.add_row(span.state, f"{span.entered_s:.2f}", dur, span.trigger)
    out.print(t)
    if result.estimate:
        e = result.estimate
        p = e["T_sp_sh"]
        out.print(
            f"estimate: x {p['x_mm']:.3f} mm, y {p['y_mm']:.3f} mm, θ {p['theta_deg']:.2f}°, "
            f"confidence {e['confidence']:.2f}, margin {e['margin']:.2f}, "
            f"ambiguous {e['ambiguous']}, {e['method']}",
            highlight=False,
        )
    if result.wrench_samples:
        out.print(
            f"insertion: {result.wrench_samples} wrench samples, "
            f"peak Fz {result.max_force_n:.1f} N, "
            f"limit {result.force_limit_n} N",
            highlight=False,
        )
    out.print(f"cause: {result.cause}", highlight=False, soft_wrap=True)
    raise typer.Exit(result.exit_code)


@logs_app.command("ls")
def logs_ls(
    log_dir: Path = typer.Option(Path("logs"), help="log folder"),
    failed: bool = typer.Option(False, "--failed", help="only failed cycles"),
    recipe: str | None = typer.Option(None, help="only this recipe"),
    since: str | None = typer.Option(None, help="only runs that started at or after this ISO date"),
) -> None:
    """List the runs in a folder's index."""
    from cell.logquery import select

    rows = select(log_dir, failed, recipe, since)
    for r in rows:
        cause = r["cause"] if r["outcome"] != "success" else ""
        print(f"{r['start'][:19]}  {r['outcome']:8s}  {r['recipe']:12s}  {r['file']}  {cause}")
    err.print(f"{len(rows)} run(s)")


@logs_app.command("stats")
def logs_stats(log_dir: Path = typer.Option(Path("logs"), help="log folder")) -> None:
    """Success rate, failure causes and median cycle time per recipe."""
    from cell.logquery import stats

    t = Table("recipe", "runs", "success", "median cycle (s)", "failure causes")
    for name, s in stats(log_dir).items():
        causes = "; ".join(f"{n} × {c}" for c, n in s["causes"].items())
        t.add_row(
            name,
            str(s["runs"]),
            f"{100 * s['success_rate']:.1f} %",
            f"{s['median_cycle_s']:.2f}",
            causes,
        )
    out.print(t)


@logs_app.command("verify")
def logs_verify(log_dir: Path = typer.Option(Path("logs"), help="log folder")) -> None:
    """Check the index's hash chain and every log's SHA-256. Exit 2 when anything is wrong."""
    from cell import logindex

    problems = logindex.verify(log_dir)
    for p in problems:
        err.print(str(p), highlight=False, markup=False)
    n = len(logindex.read(log_dir))
    if problems:
        err.print(f"{len(problems)} problem(s) in {log_dir} ({n} indexed runs)")
        raise typer.Exit(2)
    out.print(f"OK: {n} indexed runs, chain and files intact")


@logs_app.command("repair")
def logs_repair(
    logs: list[Path] = typer.Argument(..., help="interrupted logs (*.mcap.part)"),
) -> None:
    """Rewrite interrupted logs into fully indexed files and add them to the index."""
    from cell import logindex
    from cell.audit import audit_log
    from cell.errors import LogError
    from cell.logrepair import repair

    bad = 0
    for p in logs:
        try:
            before = audit_log(p)
            fixed, torn = repair(p)
        except LogError as exc:
            bad += 1
            err.print(str(exc), highlight=False, markup=False)
            continue
        logindex.append(
            fixed.parent,
            {
                "run_id": before.run_id,
                "start": "",
                "end": "",
                "recipe": before.recipe,
                "recipe_hash": "",
                "outcome": "interrupted",
                "cause": before.cause,
                "file": fixed.name,
                "sha256": logindex.file_sha256(fixed),
            },
        )
        out.print(f"repaired {p} -> {fixed} ({before.cause})", highlight=False)
    raise typer.Exit(2 if bad else 0)


@app.command()
def replay(
    paths: list[Path] = typer.Argument(..., help="run logs, or folders of them"),
    estimator: str | None = typer.Option(None, help="estimator plugin to replay with"),
    recipe: Path | None = typer.Option(None, help="recipe file instead of the logged one"),
    cell: Path | None = typer.Option(None, help="cell config instead of the logged one"),
    failed: bool = typer.Option(False, "--failed", help="in folders, only failed runs"),
) -> None:
    """Re-run estimation (and the simulated insertion) on logged frames; before/after table."""
    from cell import logindex
    from cell.replay import replay_log

    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            entries = logindex.read(p)
            names = [e["file"] for e in entries if not failed or e.get("outcome") != "success"]
            if not entries:  # no index: every finished log in the folder
                names = sorted(f.name for f in p.glob("*.mcap"))
            files += [p / n for n in names]
        else:
            files.append(p)
    if not files:
        _fail("no run logs to replay")
    t = Table(
        "log",
        "logged estimate",
        "replayed",
        "same",
        "error before",
        "error after",
        "outcome before",
        "outcome after",
        title=f"replay ({estimator or 'logged estimator'})",
    )
    bad = 0

    def fmt(est):
        if not est:
            return "-"
        p = est["T_sp_sh"]
        return (
            f"{p['x_mm']:.3f}, {p['y_mm']:.3f} mm, {p['theta_deg']:.2f}° ({est['confidence']:.2f})"
        )

    def err_txt(e):
        return "-" if e is None else f"{e[0]:.3f} mm {e[1]:.2f}°"

    for f in files:
        try:
            r = replay_log(f, estimator, recipe, cell)
        except CellError as exc:
            bad += 1
            err.print(str(exc), highlight=False, markup=False)
            continue
        t.add_row(
            f.name,
            fmt(r.logged),
            fmt(r.replayed),
            "yes" if r.identical else "no",
            err_txt(r.logged_error),
            err_txt(r.replayed_error),
            r.logged_outcome,
            r.replayed_outcome or "-",
        )
        if r.note:
            err.print(f"{f.name}: {r.note}", highlight=False, markup=False)
    out.print(t)
    raise typer.Exit(2 if bad else 0)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
