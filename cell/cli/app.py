"""The ``cell`` application: the Typer app and its sub-command groups, the consoles, the
shared option texts, and :func:`main`, which turns any uncaught error into one line and an
exit code. Commands live in the sibling modules, one per group."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from cell.errors import CellError

HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}
app = typer.Typer(
    help="touch2insert cell controller: insert connectors by touch.",
    no_args_is_help=True,
    context_settings=HELP_OPTIONS,
)


def _version(value: bool) -> None:
    if value:
        from cell import __version__

        print(f"touch2insert {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", "-V", callback=_version, is_eager=True, help="print the version"
    ),
) -> None:
    """touch2insert cell controller: insert connectors by touch.

    Exit codes: 0 success, 1 a cycle failed, 2 bad input or a damaged log, 3 an internal
    error (a bug), 130 after an e-stop (Ctrl-C), 143 after SIGTERM."""


recipes_app = typer.Typer(help="Check connector recipes and cell configs.", no_args_is_help=True)
plugins_app = typer.Typer(help="Inspect installed plugins.", no_args_is_help=True)
app.add_typer(recipes_app, name="recipes")
app.add_typer(plugins_app, name="plugins")
err = Console(stderr=True, soft_wrap=True)
# tables must not be cut when stdout is a file or a pipe
out = Console() if sys.stdout.isatty() else Console(width=200)


RECIPE_HELP = (
    "connector recipe: a .yaml file, or a name looked up in ./recipes/connectors, then in the "
    "shipped recipes"
)
CELL_HELP = (
    "cell config (plugins, frames): a .yaml file, or a name looked up in ./recipes/cells, then "
    "in the shipped ones (sim: the simulated cell)"
)


def _fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    raise typer.Exit(code)


def progress_bar(label: str | None = None, disable: bool = False) -> Progress:
    """A progress bar on stderr with elapsed time and an estimate of the time left; without
    a ``label`` it shows its task's description (which the caller updates)."""
    return Progress(
        TextColumn(label if label is not None else "{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=err,
        transient=True,
        disable=disable,
    )


calibrate_app = typer.Typer(
    help="Calibrate a gradient model: from simulated presses, from a sensor's own "
    "(--from CALIB_DIR), or collect those presses (calibrate collect).",
    invoke_without_command=True,
)
app.add_typer(calibrate_app, name="calibrate")
bench_app = typer.Typer(help="Seeded benchmarks on the simulated cell.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
logs_app = typer.Typer(help="List, summarise, verify and repair run logs.", no_args_is_help=True)
app.add_typer(logs_app, name="logs")

LOG_DIR_OPTION = typer.Option(Path("logs"), help="log folder (the one `cell run --log-dir` wrote)")


#: exit code of an internal error (a bug, not a failed cycle or bad input)
CRASH_EXIT = 3


def main() -> None:
    """The ``cell`` command: any error the code did not expect is one line and exit 3, never a
    traceback that reads like a failed cycle (exit 1) or bad input (exit 2)."""
    try:
        app(standalone_mode=True)
    except (SystemExit, KeyboardInterrupt):
        raise
    except CellError as exc:  # an expected failure a command did not catch: bad input
        err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
        sys.exit(2)
    except OSError as exc:  # a path the user gave that cannot be read or written
        where = exc.filename if exc.filename is not None else ""
        err.print(
            f"[bold red]error:[/] {escape(str(where))}: {escape(exc.strerror or str(exc))}",
            highlight=False,
        )
        sys.exit(2)
    except RecursionError:
        err.print("[bold red]error:[/] input nested too deeply to process", highlight=False)
        sys.exit(2)
    except Exception as exc:  # noqa: BLE001 - the last line of defence, reported as such
        where = exc.__traceback__
        while where is not None and where.tb_next is not None:
            where = where.tb_next
        loc = f" at {where.tb_frame.f_code.co_filename}:{where.tb_lineno}" if where else ""
        err.print(
            f"[bold red]internal error:[/] {type(exc).__name__}: {str(exc)[:300]}{loc} "
            "(a bug: please report it with the command)",
            highlight=False,
        )
        sys.exit(CRASH_EXIT)


EXECUTOR_OPTION = typer.Option(
    "local", help="where the work runs: local (this process), or ray (tasks on a Ray "
    "cluster: a local instance on loopback unless --address names one); the results are the same"
)  # fmt: skip
ADDRESS_OPTION = typer.Option(
    None, help="a Ray cluster's address (ray://HOST:10001 or HOST:6379) for --executor ray"
)
WORKERS_OPTION = typer.Option(
    None, min=1, help="CPUs of the local Ray instance --executor ray starts (default: all)"
)


def _executor(name: str, address: str | None, workers: int | None = None):
    """The executor the options name, or exit 2 naming what is wrong."""
    from cell.executor import make_executor

    if workers is not None and (name != "ray" or address):
        _fail("--workers sizes the local Ray instance: it needs --executor ray and no --address")
    try:
        return make_executor(name, address, workers)
    except ValueError as exc:
        _fail(str(exc))
