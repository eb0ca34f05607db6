"""``cell audit``, ``cell logs`` and ``cell replay``: read, list, verify, repair and re-run
logged cycles."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from cell.cli.app import (
    ADDRESS_OPTION,
    EXECUTOR_OPTION,
    LOG_DIR_OPTION,
    WORKERS_OPTION,
    _executor,
    _fail,
    app,
    err,
    logs_app,
    out,
)
from cell.cli.textout import show
from cell.errors import CellError


@app.command()
def audit(
    log: Path = typer.Argument(..., help="a run log (.mcap, or an interrupted .mcap.part)"),
    json_out: bool = typer.Option(False, "--json", help="print the audit as one JSON document"),
    report: Path | None = typer.Option(
        None, "--out", "--report", help="also write an HTML report and PNGs into this folder"
    ),
) -> None:
    """What happened in a cycle and why.

    Exit 0 success, 1 failed cycle, 2 unreadable or tampered log.
    """
    from cell.errors import LogError
    from cell.logs import index as logindex
    from cell.logs.audit import audit_log

    try:
        result = audit_log(log)
        entry = logindex.entry_for(log)
        if entry is not None and entry.get("sha256") != logindex.file_sha256(log):
            raise LogError(f"{log}: tampered: its SHA-256 differs from the index entry")
        if report is not None:
            from cell.logs.report import write_report

            html_path = write_report(log, report)
            err.print(f"report: {html_path}", highlight=False)
    except LogError as exc:
        _fail(str(exc))
    if json_out:
        print(json.dumps(result.as_json(), indent=2))
        raise typer.Exit(result.exit_code)
    colour = {"success": "green", "failed": "red"}.get(result.outcome, "yellow")
    out.print(
        f"[bold]{result.run_id}[/]  recipe {result.recipe}  "
        f"seed {'?' if result.seed is None else result.seed}  "
        f"[{colour}]{result.outcome.upper()}[/]"
        + ("" if result.complete else "  (interrupted log)")
    )
    unit = "s" if result.clock == "?" else f"{result.clock} s"
    t = Table("state", f"entered ({unit})", f"duration ({unit})", "via")
    for span in result.states:
        dur = "" if span.duration_s is None else f"{span.duration_s:.2f}"
        t.add_row(span.state, f"{span.entered_s:.2f}", dur, span.trigger)
    show(out, t)
    if result.estimate:
        e = result.estimate
        p = e["T_sp_sh"]
        out.print(
            f"estimate: x {p['x_mm']:.3f} mm, y {p['y_mm']:.3f} mm, θ {p['theta_deg']:.2f}°, "
            f"confidence {e['confidence']:.2f}, margin {e['margin']:.2f}, "
            f"ambiguous {e['ambiguous']}, "
            + ("opening cut by the view, " if e.get("opening_cut_by_view") else "")
            + e["method"],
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


def _require_log_dir(log_dir: Path) -> None:
    """Exit 2 when ``log_dir`` does not exist; say so on stderr when it holds no index
    (nothing was logged there)."""
    from cell.logs import index as logindex

    if not log_dir.is_dir():
        _fail(f"{log_dir}: no such log folder (--log-dir names the folder `cell run` logged to)")
    if not (log_dir / logindex.INDEX_NAME).is_file():
        err.print(f"note: {log_dir} has no {logindex.INDEX_NAME}: no run was logged there")


@logs_app.command("ls")
def logs_ls(
    log_dir: Path = LOG_DIR_OPTION,
    failed: bool = typer.Option(False, "--failed", help="only failed cycles"),
    recipe: str | None = typer.Option(None, help="only this recipe (its name)"),
    since: str | None = typer.Option(
        None,
        help="only runs that started at or after this: an ISO date or time (local unless it "
        "has a zone), today, yesterday, or an age (30m, 12h, 7d, 2w)",
    ),
    json_out: bool = typer.Option(False, "--json", help="print the index entries as JSON"),
) -> None:
    """List the runs in a folder's index."""
    from cell.logs.query import parse_since, select

    if since is not None:
        try:
            parse_since(since)
        except ValueError as exc:
            _fail(str(exc))
    _require_log_dir(log_dir)
    rows = select(log_dir, failed, recipe, since)
    if json_out:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
        return
    for r in rows:
        cause = r["cause"] if r["outcome"] != "success" else ""
        name = f"{r['file']} (pruned)" if "pruned" in r else r["file"]
        print(f"{r['start'][:19]}  {r['outcome']:8s}  {r['recipe']:12s}  {name}  {cause}")
    err.print(f"{len(rows)} run(s)")


#: the retention's settings, shared by `cell logs prune` and `cell serve`
MAX_AGE_OPTION = typer.Option(None, help="retention: remove successful cycles' logs older than "
                              "this (days)")  # fmt: skip
KEEP_FAILED_OPTION = typer.Option(None, help="retention: remove failed cycles' logs older than "
                                  "this (days; at least --max-age-days)")  # fmt: skip
MAX_LOG_MB_OPTION = typer.Option(None, help="retention: then remove the oldest (successful "
                                 "first) until the logs fit in this (MB)")  # fmt: skip


@logs_app.command("prune")
def logs_prune(
    log_dir: Path = LOG_DIR_OPTION,
    max_age_days: float | None = MAX_AGE_OPTION,
    keep_failed_days: float | None = KEEP_FAILED_OPTION,
    max_log_mb: float | None = MAX_LOG_MB_OPTION,
    dry_run: bool = typer.Option(False, "--dry-run", help="say what would go, remove nothing"),
    json_out: bool = typer.Option(False, "--json", help="print the report as JSON"),
) -> None:
    """Keep the log folder within its disk budget: remove old logs, failed cycles' last. The
    index keeps every line; a removed log is listed as pruned (a signed ledger,
    pruned.jsonl), and `cell logs verify` accepts it as such."""
    from cell.logs.retention import RetentionPolicy, prune

    _require_log_dir(log_dir)
    report = prune(log_dir, RetentionPolicy(max_age_days, keep_failed_days, max_log_mb),
                   dry_run=dry_run)  # fmt: skip
    if json_out:
        sys.stdout.write(json.dumps(report.as_dict(), indent=2) + "\n")
        return
    verb = "would remove" if dry_run else "removed"
    for name, reason in report.removed:
        print(f"{verb} {name}  ({reason})")
    err.print(f"{verb} {len(report.removed)} log(s), {report.freed_bytes / 1e6:.1f} MB; kept "
              f"{report.kept}, {report.kept_bytes / 1e6:.1f} MB")  # fmt: skip


@logs_app.command("stats")
def logs_stats(
    log_dir: Path = LOG_DIR_OPTION,
    json_out: bool = typer.Option(False, "--json", help="print the statistics as JSON"),
) -> None:
    """Success rate, failure causes and median cycle time per recipe."""
    from cell.logs.query import stats

    _require_log_dir(log_dir)
    per_recipe = stats(log_dir)
    if json_out:
        doc = {
            name: {k: v for k, v in s.items() if k in ("runs", "success_rate", "median_cycle_s",
                                                       "causes")}
            for name, s in per_recipe.items()
        }  # fmt: skip
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    t = Table("recipe", "runs", "success", "median cycle (s)", "failure causes")
    for name, s in per_recipe.items():
        causes = "; ".join(f"{n} × {c}" for c, n in s["causes"].items())
        t.add_row(
            name,
            str(s["runs"]),
            f"{100 * s['success_rate']:.1f} %",
            "-" if s["median_cycle_s"] is None else f"{s['median_cycle_s']:.2f}",
            causes,
        )
    show(out, t)


@logs_app.command("verify")
def logs_verify(
    log_dir: Path = LOG_DIR_OPTION,
    json_out: bool = typer.Option(False, "--json", help="print the problems as JSON"),
) -> None:
    """Check the index's hash chain and every log's SHA-256. Exit 2 when anything is wrong."""
    from cell.logs import index as logindex

    _require_log_dir(log_dir)
    problems = logindex.verify(log_dir)
    n = len(logindex.read(log_dir))
    if json_out:
        doc = {"log_dir": str(log_dir), "indexed_runs": n, "problems": [str(p) for p in problems]}
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    else:
        for p in problems:
            err.print(str(p), highlight=False, markup=False)
        if problems:
            err.print(f"{len(problems)} problem(s) in {log_dir} ({n} indexed runs)")
        else:
            out.print(f"OK: {n} indexed runs, chain and files intact")
    if problems:
        raise typer.Exit(2)


@logs_app.command("layout")
def logs_layout(
    out_file: Path | None = typer.Option(None, "--out", help="file to write (default: stdout)"),
) -> None:
    """The Foxglove layout for run logs and the live view (Layouts → Import from file)."""
    from plugins.logger.foxglove_layout import layout_json

    text = layout_json()
    if out_file is None:
        sys.stdout.write(text)
        return
    out_file.write_text(text, encoding="utf-8")
    out.print(f"wrote {out_file}", highlight=False)


@logs_app.command("repair")
def logs_repair(
    logs: list[Path] = typer.Argument(
        None, help="interrupted logs (*.mcap.part), or finished logs the index does not list"
    ),
    index: bool = typer.Option(
        False, "--index", help="rewrite the folder's damaged index (--log-dir)"
    ),
    log_dir: Path = typer.Option(Path("logs"), help="log folder, for --index"),
    adopt_unsigned: bool = typer.Option(
        False, help="with --index: keep and sign lines written before indexes were signed"
    ),
) -> None:
    """Rewrite interrupted logs into fully indexed files; index finished logs the index misses;
    with --index, rewrite a damaged index keeping every valid line (the others are set aside
    in index.rejected.jsonl). Exit 2 if anything could not be repaired."""
    from cell.errors import LogError
    from cell.logs import index as logindex
    from cell.logs.audit import audit_log
    from cell.logs.repair import repair

    if not logs and not index:
        _fail("name logs to repair, or --index to repair a folder's index")
    bad = 0
    if index:
        if not log_dir.is_dir():
            _fail(f"{log_dir}: no such log folder")
        rep = logindex.repair(log_dir, adopt_unsigned)
        for line in rep.rejected:
            err.print(f"set aside {line}", highlight=False, markup=False)
        out.print(
            f"index of {log_dir}: {rep.kept} line(s) kept, {len(rep.rejected)} set aside in "
            f"{logindex.REJECTED_NAME}, {len(rep.indexed)} unindexed log(s) added",
            highlight=False,
        )
    for p in logs or []:
        try:
            if p.name.endswith(".mcap") and p.is_file() and logindex.entry_for(p) is None:
                logindex.append(p.parent, logindex.entry_from_log(p))
                out.print(f"indexed {p} (a finished log the index did not list)", highlight=False)
                continue
            before = audit_log(p)
            fixed, torn = repair(p)
        except LogError as exc:
            bad += 1
            err.print(str(exc), highlight=False, markup=False)
            continue
        entry = logindex.entry_of_file(
            fixed,
            run_id=before.run_id,
            recipe=before.recipe,
            outcome="interrupted",
            cause=before.cause,
        )
        logindex.append(fixed.parent, entry)
        out.print(f"repaired {p} -> {fixed} ({before.cause})", highlight=False)
    raise typer.Exit(2 if bad else 0)


def _estimate_text(est: dict | None) -> str:
    """A logged or replayed estimate in one cell: pose and (confidence)."""
    if not est:
        return "-"
    p = est["T_sp_sh"]
    return f"{p['x_mm']:.3f}, {p['y_mm']:.3f} mm, {p['theta_deg']:.2f}° ({est['confidence']:.2f})"


def _error_text(e: tuple[float, float] | None) -> str:
    return "-" if e is None else f"{e[0]:.3f} mm {e[1]:.2f}°"


@app.command()
def replay(
    paths: list[Path] = typer.Argument(
        ..., help="run logs, folders of them, or a fleet's tree (every log folder under it)"
    ),
    estimator: str | None = typer.Option(None, help="estimator plugin to replay with"),
    recipe: str | None = typer.Option(None, help="recipe (file or name) instead of the logged one"),
    cell: str | None = typer.Option(None, help="cell config (file or name) instead of the logged"),
    failed: bool = typer.Option(False, "--failed", help="in folders, only failed runs"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object per log"),
    calibration: Path | None = typer.Option(
        None,
        help="recorded sessions: estimate with the touch2insert estimator on this "
        "sensor calibration (cell calibrate --from)",  # fmt: skip
    ),
    executor: str = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    workers: int | None = WORKERS_OPTION,
) -> None:
    """Re-run estimation (and the simulated insertion) on logged frames; before/after table,
    then the logs whose decision changed (outcome, or estimate against refusal). With
    --executor ray each log is a task; the table is the same, in the same order. A folder
    recorded by the camera plugin (its `record` param) is a session: each hole frame is
    estimated again with the cell's estimator (or --calibration).

    Exit 0 when every log replayed, 2 when any could not be read."""
    from cell.logs.replay import changed_decision, logs_to_replay, replay_or_refusal
    from cell.runner import resolve_cell, resolve_recipe

    missing = [p for p in paths if not p.exists()]
    if missing:
        _fail(f"{missing[0]}: no such run log or folder")
    if _replayed_as_sessions(paths, recipe, cell, calibration, json_out):
        return
    try:
        recipe_path = resolve_recipe(recipe) if recipe else None
        cell_path = resolve_cell(cell) if cell else None
    except CellError as exc:
        _fail(str(exc))
    files = logs_to_replay(paths, failed)
    if not files:
        _fail("no run logs to replay" + (" (no failed runs)" if failed else ""))
    t = Table("log", "logged estimate", "replayed", "same", "error before", "error after",
              "outcome before", "outcome after",
              title=f"replay ({estimator or 'logged estimator'})")  # fmt: skip
    bad = 0
    with _executor(executor, address, workers) as runner:
        replays = runner.map(replay_or_refusal, (estimator, recipe_path, cell_path), files)
    changed = []
    for f, (r, why) in zip(files, replays, strict=True):
        if r is None:
            bad += 1
            err.print(f"[bold red]error:[/] {escape(why)}", highlight=False)
            continue
        if changed_decision(r):
            changed.append(r)
        if json_out:
            print(json.dumps(r.as_dict(), default=str), flush=True)
            continue
        t.add_row(
            f.name,
            _estimate_text(r.logged),
            _estimate_text(r.replayed),
            "yes" if r.identical else "no",
            _error_text(r.logged_error),
            _error_text(r.replayed_error),
            r.logged_outcome,
            r.replayed_outcome or "-",
        )
        if r.note:
            err.print(f"{f.name}: {r.note}", highlight=False, markup=False)
    if not json_out and t.row_count:
        show(out, t)
        out.print(f"changed decisions: {len(changed)} of {t.row_count}", highlight=False)
        for r in changed:
            out.print(f"  {escape(Path(r.file).name)}: {r.logged_outcome} → "
                      f"{r.replayed_outcome or 'no outcome'}"
                      f"{' (estimate refused)' if r.replayed is None else ''}",
                      highlight=False)  # fmt: skip
    raise typer.Exit(2 if bad else 0)


def _replayed_as_sessions(paths: list[Path], recipe: str | None, cell: str | None,
                          calibration: Path | None, json_out: bool) -> bool:  # fmt: skip
    """Replay ``paths`` if they are recorded sessions (True), or leave them to the log
    replay (False); a mix of both, or --calibration for logs, is refused."""
    from cell.session import is_session

    sessions = [p for p in paths if p.is_dir() and is_session(p)]
    if sessions and len(sessions) != len(paths):
        _fail("give recorded sessions or run logs, not both")
    if sessions:
        _replay_sessions(sessions, recipe, cell, calibration, json_out)
        return True
    if calibration is not None:
        _fail("--calibration is for recorded sessions (cell replay SESSION_FOLDER)")
    return False


def _replay_sessions(folders: list[Path], recipe: str | None, cell: str | None,
                     calibration: Path | None, json_out: bool) -> None:  # fmt: skip
    """``cell replay`` on recorded sessions: one row per hole frame."""
    from cell.estimate_files import replay_session
    from cell.recipe import load_cell, load_recipe
    from cell.runner import resolve_cell, resolve_recipe

    try:
        r = load_recipe(resolve_recipe(recipe)) if recipe else None
        c = load_cell(resolve_cell(cell or "sim"))
        results = [(f, replay_session(f, r, c, calibration)) for f in folders]
    except CellError as exc:
        _fail(str(exc))
    title = f"replay of recorded sessions ({calibration or 'the cell estimator'})"
    t = Table("session", "hole frame", "estimate", "confidence", "the cell would", title=title)
    for folder, rows in results:
        for row in rows:
            if json_out:
                print(json.dumps(row.as_dict(), default=str), flush=True)
                continue
            if row.found is None:
                t.add_row(folder.name, row.hole.name, "-", "-", escape(f"refuse: {row.refused}"))
                continue
            e = row.found.estimate
            t.add_row(folder.name, row.hole.name, _estimate_text(e.as_dict()),
                      f"{e.confidence:.2f}", escape(row.found.retouch or "insert"))  # fmt: skip
    if not json_out:
        show(out, t)
