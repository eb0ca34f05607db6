"""``cell logs export`` and ``cell logs query``: a fleet's logs as Parquet, asked with SQL."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from cell.cli.app import _fail, err, logs_app, out
from cell.cli.textout import show
from cell.errors import LogError


@logs_app.command("export")
def logs_export(
    log_dirs: list[Path] = typer.Argument(
        ...,
        help="log folders, or folders holding many (every folder with an index.jsonl "
        "at or under them is one cell's)",  # fmt: skip
    ),
    parquet: Path = typer.Option(..., "--parquet", help="the fleet export's folder"),
) -> None:
    """Write the log folders' runs (index line and summary) as Parquet partitioned by cell and
    month; incremental: only index lines added since the last export are read."""
    from cell.logs.fleet import export

    try:
        report = export(log_dirs, parquet)
    except LogError as exc:
        _fail(str(exc))
    for folder in report.re_exported:
        err.print(f"note: {escape(folder)}: its index was rewritten since the last export; "
                  "exported again from its first line", highlight=False)  # fmt: skip
    older = f" ({report.from_logs} summaries read from older logs)" if report.from_logs else ""
    out.print(
        f"{report.rows} new run(s) from {report.folders} log folder(s) in {report.files} "
        f"file(s){older}, {report.seconds:.2f} s → {escape(str(parquet))}",
        highlight=False,
    )


@logs_app.command("query")
def logs_query(
    sql: str | None = typer.Argument(None, help="SQL over the table `runs` (DuckDB)"),
    named: str | None = typer.Option(None, "--named", help="run a named query (--list shows)"),
    list_named: bool = typer.Option(False, "--list", help="list the named queries"),
    parquet: Path | None = typer.Option(None, "--parquet", help="a fleet export's folder"),
    log_dir: list[Path] = typer.Option(
        [], "--log-dir", help="log folder(s) read directly instead of an export"
    ),
    json_out: bool = typer.Option(False, "--json", help="print the rows as JSON objects"),
) -> None:
    """Ask logged cycles a question in SQL: one row per cycle in the table `runs` (columns:
    `cell logs query "DESCRIBE runs"`), from a fleet's Parquet export or log folders."""
    from cell.logs import sql as fleet_sql

    if list_named:
        for name, (what, text) in fleet_sql.NAMED.items():
            out.print(f"[bold]{name}[/]: {what}\n  {escape(text)}")
        return
    if (sql is None) == (named is None):
        _fail("give either SQL or --named NAME (cell logs query --list shows the names)")
    if named is not None:
        if named not in fleet_sql.NAMED:
            _fail(f"no named query {named!r}; named queries: {', '.join(fleet_sql.NAMED)}")
        sql = fleet_sql.NAMED[named][1]
    try:
        con = fleet_sql.connect(parquet, log_dir or None)
        columns, rows = fleet_sql.run(con, sql)
    except LogError as exc:
        _fail(str(exc))
    if json_out:
        doc = [dict(zip(columns, row, strict=True)) for row in rows]
        sys.stdout.write(json.dumps(doc, indent=2, default=str) + "\n")
        return
    t = Table(*columns)
    for row in rows:
        t.add_row(*("" if v is None else str(v) for v in row))
    show(out, t)
    err.print(f"{len(rows)} row(s)")
