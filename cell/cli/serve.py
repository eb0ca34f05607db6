"""``cell serve``: the cell as a production machine a PLC or MES drives over OPC UA."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from cell.cli.app import CELL_HELP, app, err


@app.command()
def serve(
    cell: str = typer.Option("sim", "--cell", help=CELL_HELP),
    endpoint: str = typer.Option(
        "opc.tcp://127.0.0.1:4840", help="OPC UA endpoint to listen at (loopback by default)"
    ),
    state_dir: Path = typer.Option(
        Path("production"), help="folder of the job, part and counter database (SQLite)"
    ),
    log_dir: Path = typer.Option(Path("logs"), help="folder of the cycle logs"),
    seed: int = typer.Option(0, help="simulation seed (the simulated cells)"),
    estimator: str | None = typer.Option(None, help="estimator plugin (default: the cell's)"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every command and abort"),
) -> None:
    """Run the cell all shift as a PackML machine served over OPC UA.

    A PLC or MES stores jobs (recipe × quantity), starts, holds, stops and aborts them, and
    reads every part's result; see the README's "Running in production" for the address
    space. Jobs, results and counters survive a restart (STATE_DIR/production.sqlite): a job
    interrupted by a crash resumes with its next part after Reset and Start. SIGTERM or
    Ctrl-C stop the server; a running cycle goes to its safe state first.
    """
    import asyncio

    from cell.production.serve import ServeOptions, serve_until_stopped

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip
    for noisy in ("asyncua", "transitions"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    options = ServeOptions(cell, endpoint, state_dir, log_dir, seed, estimator)

    def ready(service) -> None:
        err.print(
            f"serving cell {service.cell_name} at {endpoint} (state {state_dir}, logs "
            f"{log_dir}); {service.machine.current.value}. Ctrl-C to stop.",
            highlight=False,
        )

    asyncio.run(serve_until_stopped(options, ready))
