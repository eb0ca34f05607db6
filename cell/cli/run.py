"""``cell run``, ``cell machine`` and ``cell doctor``: cycles on a cell, the state diagram,
the device check."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from cell.cli.app import (
    CELL_HELP,
    RECIPE_HELP,
    _fail,
    app,
    err,
    out,
    progress_bar,
)
from cell.cli.textout import show
from cell.errors import CellError


def _cycle_line(res) -> str:
    """One cycle as ``cell run`` prints it: outcome, error against the truth, time, cause."""
    e = res.error
    err_txt = f"err {e['trans_mm']:.3f} mm {e['rot_deg']:.2f}°" if e else "err n/a"
    if e and res.estimate_refused:
        err_txt += " refused"  # the error of the estimate the cell refused, never acted on
    colour = "green" if res.outcome == "success" else "red"
    return (
        f"cycle {res.cycle:3d}  [{colour}]{res.outcome:7s}[/]  {err_txt:24s} "
        f"cycle {res.cycle_s:5.2f} s  " + (escape(res.cause) if res.outcome != "success" else "")
    )


def _summary_table(s: dict, log_dir: Path) -> Table:
    """The run's summary (:func:`cell.runner.summarize`) as a two-column table."""
    t = Table(title="summary", show_header=False)
    t.add_row("success", f"{s['success']}/{s['cycles']} ({100 * s['success_rate']:.1f} %)")
    if s["mean_trans_mm"] is not None:
        t.add_row(
            "translation error",
            f"mean {s['mean_trans_mm']:.3f} mm, worst {s['max_trans_mm']:.3f} mm",
        )
        t.add_row("rotation error", f"mean {s['mean_rot_deg']:.2f}°, worst {s['max_rot_deg']:.2f}°")
    if s["refused_estimates"]:
        t.add_row("refused estimates", f"{s['refused_estimates']} (not in the errors above)")
    if s["median_estimate_s"] is not None:
        t.add_row("median estimate time", f"{s['median_estimate_s']:.3f} s")
    t.add_row("median cycle time", f"{s['median_cycle_s']:.2f} s (wall)")
    for cause, n in s["failure_causes"].items():  # a group of one: the cause in full
        shown = s["failure_examples"][cause] if n == 1 else cause
        t.add_row("failure", escape(f"{n} × {shown}"))
    t.add_row("logs", str(log_dir))
    return t


@app.command()
def run(
    recipe: str = typer.Argument(..., help=RECIPE_HELP),
    cell: str = typer.Option("sim", help=CELL_HELP),
    cycles: int = typer.Option(1, min=1, help="number of insertion attempts"),
    seed: int = typer.Option(0, help="seed of the simulated world and sensor noise"),
    estimator: str | None = typer.Option(None, help="estimator plugin name (overrides the cell's)"),
    log_dir: Path = typer.Option(Path("logs"), help="folder for the per-cycle MCAP logs"),
    json_lines: bool = typer.Option(False, "--json", help="print one JSON object per cycle"),
    live: bool = typer.Option(False, "--live", help="also stream to the Foxglove app (WebSocket)"),
    live_host: str = typer.Option("127.0.0.1", help="live view address"),
    live_port: int = typer.Option(8765, help="live view port (0 picks a free one)"),
) -> None:
    """Run insertion cycles; one line per cycle, then a summary. Exit 1 if any cycle failed.

    Ctrl-C is an e-stop and SIGTERM a controlled stop: the motion stops within one control
    period, the cycle takes the safe state (stop, retract, release) and is logged; no further
    cycle starts, and the exit code is 130 (Ctrl-C) or 143 (SIGTERM). A second Ctrl-C during
    the safe state's retract forces the stop: the arm holds where it is.
    """
    from cell.estop import EStop, install_stop_signals
    from cell.runner import Runner, resolve_recipe, summarize

    estop = EStop()
    install_stop_signals(estop)
    try:
        with err.status("warming up: connecting the plugins, compiling the simulator and models"):
            runner = Runner(
                resolve_recipe(recipe),
                cell,
                seed,
                estimator,
                log_dir,
                estop=estop,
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
            f"estimator {label}, seed {seed}, {cycles} cycle(s) "
            f"(warm-up {runner.warm_up_s:.1f} s)"
        )
    progress = progress_bar(disable=json_lines)  # the task's description: cycle and state
    with progress:
        task = progress.add_task("cycle 0", total=cycles)
        runner.observers.append(
            lambda _cycle, state: progress.update(
                task, description=f"cycle {len(results)}: {state}"
            )
        )
        for res in runner.run(cycles):
            results.append(res)
            if json_lines:
                print(json.dumps(res.as_json()), flush=True)
            else:
                out.print(_cycle_line(res), highlight=False, soft_wrap=True)
            progress.advance(task)
    runner.close()
    s = summarize(results)
    if not json_lines:
        show(out, _summary_table(s, log_dir))
    if estop.requested:  # 128 + the signal's number, as a shell reports a stopped command
        first = estop.first
        err.print(f"[yellow]stopped: {first.reason}; {len(results)} cycle(s) run[/]")
        raise typer.Exit(143 if first.source == "SIGTERM" else 130)
    raise typer.Exit(0 if s["success"] == s["cycles"] else 1)


@app.command()
def machine(
    diagram: bool = typer.Option(False, "--diagram", help="print the state diagram (mermaid)"),
    output: Path | None = typer.Option(
        None, "--out", "--output", help="write the state diagram (mermaid) to this file"
    ),
) -> None:
    """Describe the cycle's state machine: its states, or with --diagram / --out the diagram."""
    from cell.sequence import STATES, mermaid_diagram

    if not diagram and output is None:
        out.print("states: " + ", ".join(STATES))
        return
    text = mermaid_diagram()
    if output:
        output.write_text(text)
        out.print(f"wrote {output}")
    else:
        sys.stdout.write(text)


@app.command()
def doctor(
    cell: str = typer.Option(..., "--cell", help=CELL_HELP),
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
    from cell.runner import resolve_cell, resolve_recipe

    try:
        reports = check_cell(resolve_cell(cell), resolve_recipe(recipe))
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
        show(out, t)
    if not all(r.ok for r in reports):
        raise typer.Exit(1)
