"""``cell serve``: the cell as a production machine a PLC or MES drives over OPC UA."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from cell.cli.app import CELL_HELP, _fail, app, err, out
from cell.cli.logs import KEEP_FAILED_OPTION, MAX_AGE_OPTION, MAX_LOG_MB_OPTION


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
    users: Path | None = typer.Option(
        None,
        help="users file (`cell users add`): with --cert-dir, a secure endpoint "
        "(Basic256Sha256 sign-and-encrypt, no anonymous access); required beyond loopback",
    ),
    cert_dir: Path | None = typer.Option(
        None, help="folder of the server's certificate and key (generated on first use)"
    ),
    min_free_mb: float = typer.Option(
        500.0, min=0, help="hold before a part when the log folder's disk has less free (MB)"
    ),
    max_age_days: float | None = MAX_AGE_OPTION,
    keep_failed_days: float | None = KEEP_FAILED_OPTION,
    max_log_mb: float | None = MAX_LOG_MB_OPTION,
    web: str | None = typer.Option(
        None, help="serve the operator's page at HOST:PORT (e.g. 127.0.0.1:8080)"
    ),
    tls_cert: Path | None = typer.Option(None, help="the page's HTTPS certificate (PEM)"),
    tls_key: Path | None = typer.Option(None, help="the page's HTTPS key (PEM)"),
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
    for noisy in ("asyncua", "transitions"):  # their notices are not the cell's
        logging.getLogger(noisy).setLevel(logging.ERROR)
    security = None
    if (tls_cert is None) != (tls_key is None):
        _fail("--tls-cert and --tls-key go together")
    tls = (tls_cert, tls_key) if tls_cert is not None else None
    if cert_dir is not None and users is None:
        _fail("--cert-dir needs --users: a secure endpoint refuses anonymous access")
    if users is not None and cert_dir is not None:
        from cell.production.opcua_security import Security

        security = Security(users, cert_dir)
    retention = None
    if (max_age_days, keep_failed_days, max_log_mb) != (None, None, None):
        from cell.logs.retention import RetentionPolicy

        retention = RetentionPolicy(max_age_days, keep_failed_days, max_log_mb)
    options = ServeOptions(cell, endpoint, state_dir, log_dir, seed, estimator, security,
                           min_free_mb, retention, web, tls, users)  # fmt: skip

    def ready(service) -> None:
        page = f", the operator's page at http{'s' if tls else ''}://{web}/" if web else ""
        err.print(
            f"serving cell {service.cell_name} at {endpoint}{page} (state {state_dir}, logs "
            f"{log_dir}); {service.machine.current.value}. Ctrl-C to stop.",
            highlight=False,
        )

    asyncio.run(serve_until_stopped(options, ready))


report_app = typer.Typer(help="Production reports from cell serve's database.",
                         no_args_is_help=True)  # fmt: skip
app.add_typer(report_app, name="report")


def _since(value: str | None) -> str | None:
    """An ISO time, or a span back from now: ``8h``, ``30m``, ``2d``."""
    from datetime import UTC, datetime, timedelta

    if value is None:
        return None
    units = {"m": "minutes", "h": "hours", "d": "days"}
    if value[-1:] in units and value[:-1].replace(".", "", 1).isdigit():
        back = timedelta(**{units[value[-1]]: float(value[:-1])})
        return (datetime.now(UTC) - back).isoformat()
    try:
        stamp = datetime.fromisoformat(value)
    except ValueError:
        _fail(f"--since {value!r} is neither an ISO time nor a span such as 8h, 30m, 2d")
    return (stamp if stamp.tzinfo else stamp.replace(tzinfo=UTC)).isoformat()


@report_app.command("shift")
def report_shift(
    state_dir: Path = typer.Option(Path("production"), help="cell serve's --state-dir"),
    since: str | None = typer.Option(
        None, help="start: an ISO time or a span back from now (8h, 30m, 2d); default: all"
    ),
    ideal_cycle_s: float | None = typer.Option(
        None, min=0.001, help="the line's ideal cycle time, s (default: fastest 5 % of cycles)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print the report as JSON"),
) -> None:
    """Parts, good, failed by cause, OEE (availability × performance × quality) and the
    median cycle time of a shift, from the persisted results."""
    import json

    from rich.table import Table

    from cell.production.serve import DATABASE_NAME
    from cell.production.shift import shift_report
    from cell.production.store import ProductionStore

    db = state_dir / DATABASE_NAME
    if not db.exists():
        _fail(f"{db}: no production database (is --state-dir the one cell serve used?)")
    store = ProductionStore(db)
    try:
        report = shift_report(store, _since(since), ideal_cycle_s=ideal_cycle_s)
    finally:
        store.close()
    if as_json:
        print(json.dumps(report, indent=2))
        return

    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.1f} %"

    t = Table(title=f"shift {report['since'][:19]} → {report['until'][:19]} UTC",
              show_header=False)  # fmt: skip
    t.add_row("parts", str(report["parts"]))
    t.add_row("good / failed", f"{report['good']} / {report['failed']}")
    for group in report["failed_by_cause"]:
        t.add_row("failed", f"{group['parts']} × {group['cause']}")
    med = report["median_cycle_s"]
    t.add_row("median cycle time", "n/a" if med is None else f"{med:.2f} s")
    ideal = report["ideal_cycle_s"]
    t.add_row("ideal cycle time", "n/a" if ideal is None else
              f"{ideal:.2f} s ({report['ideal_cycle_source']})")  # fmt: skip
    for key in ("availability", "performance", "quality", "oee"):
        t.add_row(key.upper() if key == "oee" else key, pct(report[key]))
    for state, seconds in report["time_in_state_s"].items():
        t.add_row(f"time in {state}", f"{seconds:.0f} s")
    out.print(t)


users_app = typer.Typer(help="Users of cell serve: who may watch, who may command.",
                        no_args_is_help=True)  # fmt: skip
app.add_typer(users_app, name="users")


@users_app.command("add")
def users_add(
    file: Path = typer.Argument(..., help="users file (created if missing)"),
    name: str = typer.Argument(..., help="user name (one word)"),
    role: str = typer.Option("viewer", help="viewer (reads) or operator (also commands)"),
    password_stdin: bool = typer.Option(
        False, "--password-stdin", help="read the password from stdin (scripts)"
    ),
) -> None:
    """Add or replace a user; the file keeps only a scrypt hash of the password."""
    import getpass
    import sys

    from cell.production.users import add_user

    if password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {name}: ")
        if getpass.getpass("again: ") != password:
            _fail("the two passwords differ")
    add_user(file, name, role, password)
    err.print(f"{file}: {name} ({role})", highlight=False)


@users_app.command("list")
def users_list(file: Path = typer.Argument(..., help="users file")) -> None:
    """The users of a file and their roles (never their hashes)."""
    from cell.production.users import Users

    users = Users(file)
    for name in users.names():
        out.print(f"{name}\t{users.role_of(name)}", highlight=False)
