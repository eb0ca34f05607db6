"""A fleet's index as Parquet: ``cell logs export --parquet DIR LOG_DIR...``.

One row per logged cycle (:data:`COLUMNS`): the index line's fields, where its folder is, and
the run's summary (:mod:`cell.logs.summary`). Rows are written partitioned by cell and month,
``DIR/runs/cell=<cell>/month=<YYYY-MM>/<folder>-<first seq>-<last seq>.parquet``, so a query
over one cell or one month reads only those files (a month, not a day: a cell's day is a few
thousand rows, too few for a file of its own; ``day`` is a column).

The export is incremental: ``DIR/_manifest.json`` keeps, per log folder, the ``seq``,
``hash`` and byte offset of the last index line exported, and the next export reads the
index from that line on (checking it is still the one exported), so it reads only what is new.
A folder whose index was rewritten since (``cell logs repair``: that line is gone or changed)
is exported again from its first line, its earlier files removed. Files are written under a
temporary name and renamed; the manifest is written last, so an export cut short leaves files
past the manifest's ``seq``, which the next export removes before it writes the same rows
again: a row is never in the table twice.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cell.errors import LogError
from cell.logs import index as logindex
from cell.logs.summary import FIELDS as SUMMARY_FIELDS
from cell.logs.summary import summary_of_log

MANIFEST = "_manifest.json"
RUNS = "runs"
#: the columns each Parquet file holds (``cell`` and ``month`` are its partition's, not in it)
INDEX_COLUMNS: dict[str, str] = {
    "run_id": "string",
    "day": "string",  # the start's UTC date, YYYY-MM-DD
    "seq": "int64",
    "start": "timestamp",
    "end": "timestamp",
    "recipe": "string",
    "recipe_hash": "string",
    "outcome": "string",
    "cause": "string",
    "file": "string",
    "pruned": "bool",
    "folder": "string",
    "summary_from": "string",  # index | log | none (the log is gone: index fields only)
}
_ARROW_OF = {str: "string", int: "int64", float: "float64", bool: "bool"}
COLUMNS: dict[str, str] = {
    **INDEX_COLUMNS,
    **{k: _ARROW_OF[t] for k, t in SUMMARY_FIELDS.items() if k != "cell"},
}


def log_folders(roots: list[Path]) -> list[Path]:
    """Every log folder (one holding an index) at or under ``roots``, sorted, each once."""
    found: set[Path] = set()
    for root in roots:
        if not root.is_dir():
            raise LogError(f"{root}: no such log folder")
        found.update(p.parent.resolve() for p in root.rglob(logindex.INDEX_NAME))
    return sorted(found)


def folder_key(folder: Path) -> str:
    """A short, stable name for a log folder (its resolved path's hash)."""
    return hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:12]


def row_of_entry(folder: Path, entry: dict[str, Any], pruned: bool = False) -> dict[str, Any]:
    """One table row (with ``cell`` and ``month``) from an index line: its summary, or the log's
    when the line has none (an older line), or index fields only when the log is gone."""
    summary, source = entry.get("summary"), "index"
    if not isinstance(summary, dict):
        path = folder / str(entry["file"])
        try:
            summary, source = summary_of_log(path), "log"
        except (LogError, OSError):
            summary, source = {}, "none"
    row: dict[str, Any] = {k: entry.get(k) for k in INDEX_COLUMNS}
    row.update(
        start=entry.get("start") or None,
        end=entry.get("end") or None,
        pruned=pruned,
        folder=str(folder),
        summary_from=source,
    )
    row.update({k: summary.get(k) for k in SUMMARY_FIELDS})
    row["cell"] = row["cell"] or folder.name  # a line that does not say: its folder's name
    row["day"] = (row["start"] or "0000-00-00")[:10]
    row["month"] = row["day"][:7]
    return row


def rows_of_folder(folder: Path) -> list[dict[str, Any]]:
    """The rows of a folder's index lines, in index order."""
    from cell.logs import pruned as ledger

    gone = ledger.read(folder)
    return [row_of_entry(folder, e, e["file"] in gone) for e in logindex.read(folder)]


def arrow_table(rows: list[dict[str, Any]]):
    """The rows as a pyarrow table with the fleet schema (``cell`` and ``month`` included)."""
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(),
             "bool": pa.bool_(), "timestamp": pa.timestamp("us", tz="UTC")}  # fmt: skip
    schema = pa.schema(
        [("cell", pa.string()), ("month", pa.string())]
        + [(k, types[t]) for k, t in COLUMNS.items()]
    )
    columns = {name: [r.get(name) for r in rows] for name in schema.names}
    for name, kind in COLUMNS.items():
        if kind == "timestamp":
            columns[name] = [_timestamp(v) for v in columns[name]]
    return pa.table(columns, schema=schema)


def _timestamp(text: str | None):
    from datetime import UTC, datetime

    if not text:
        return None
    stamp = datetime.fromisoformat(text)
    return stamp if stamp.tzinfo else stamp.replace(tzinfo=UTC)


@dataclass
class ExportReport:
    """What one export did."""

    folders: int = 0
    rows: int = 0  # rows written this time
    from_logs: int = 0  # of them, summaries read from log files (older index lines)
    files: int = 0
    re_exported: list[str] = field(default_factory=list)  # folders whose index was rewritten
    seconds: float = 0.0


def export(log_roots: list[Path], out: Path) -> ExportReport:
    """Export the log folders at or under ``log_roots`` into ``out`` (module doc)."""
    from cell.logs import pruned as ledger

    t0 = time.perf_counter()
    folders = log_folders(log_roots)
    if not folders:
        named = ", ".join(map(str, log_roots))
        raise LogError(f"{named}: no log folder (one with {logindex.INDEX_NAME}) at or under it")
    out.mkdir(parents=True, exist_ok=True)
    manifest = _read_manifest(out)
    report = ExportReport()
    for folder in folders:
        report.folders += 1
        key, state = folder_key(folder), manifest.get(str(folder))
        lines, rewritten = _lines_after(folder, state)
        if rewritten:
            report.re_exported.append(str(folder))
        after = 0 if state is None or rewritten else int(state["seq"])
        _remove_files(out, key, after)  # an earlier export cut short, or a rewritten index
        if not lines:
            continue
        gone = ledger.read(folder)
        rows = [row_of_entry(folder, e, e["file"] in gone) for _, e in lines]
        report.rows += len(rows)
        report.from_logs += sum(r["summary_from"] == "log" for r in rows)
        report.files += _write(out, key, rows)
        at, last = lines[-1]
        manifest[str(folder)] = {"seq": last["seq"], "hash": last["hash"], "line_at": at}
        _write_manifest(out, manifest)
    report.seconds = time.perf_counter() - t0
    return report


def _index_lines(folder: Path, start: int = 0) -> list[tuple[int, dict[str, Any]]]:
    """(byte offset, entry) of each well-formed index line from byte ``start`` on."""
    out, pos = [], start
    with open(folder / logindex.INDEX_NAME, "rb") as f:
        f.seek(start)
        for raw in f:
            entry, _ = logindex.damage(raw)
            if entry is not None:
                out.append((pos, entry))
            pos += len(raw)
    return out


def _lines_after(folder: Path, state: dict[str, Any] | None) -> tuple[list, bool]:
    """The index lines after the one ``state`` exported last, and whether the index was
    rewritten since (that line is gone: every line is returned). Reads from the line's
    offset when it is still there, else the whole index."""

    def same(entry: dict[str, Any]) -> bool:
        return entry.get("seq") == state["seq"] and entry.get("hash") == state["hash"]

    if state is not None and isinstance(state.get("line_at"), int):
        lines = _index_lines(folder, state["line_at"])
        if lines and lines[0][0] == state["line_at"] and same(lines[0][1]):
            return lines[1:], False
    lines = _index_lines(folder)
    if state is None:
        return lines, False
    if any(same(e) for _, e in lines):
        return [(at, e) for at, e in lines if int(e.get("seq", 0)) > state["seq"]], False
    return lines, True


def _write(out: Path, key: str, rows: list[dict[str, Any]]) -> int:
    """Write the rows, one file per (cell, month); returns the number of files."""
    import pyarrow.parquet as pq

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["cell"], r["month"]), []).append(r)
    for (cell, month), group in groups.items():
        folder = out / RUNS / f"cell={_safe(cell)}" / f"month={month}"
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{key}-{group[0]['seq']:09d}-{group[-1]['seq']:09d}.parquet"
        table = arrow_table(group).drop_columns(["cell", "month"])
        tmp = folder / f".{name}.tmp"
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, folder / name)
    return len(groups)


def _safe(name: str) -> str:
    """A cell name as a partition folder name (no path separators or '=')."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "_"


def _remove_files(out: Path, key: str, after_seq: int) -> None:
    """Remove the folder ``key``'s files holding rows past ``after_seq``."""
    for path in (out / RUNS).glob(f"cell=*/month=*/{key}-*.parquet"):
        last = int(path.stem.rsplit("-", 1)[1])
        if last > after_seq:
            path.unlink()


def _read_manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except ValueError as exc:
        raise LogError(f"{path}: not a fleet export manifest ({exc}); remove {out} and "
                       "export again") from exc  # fmt: skip
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise LogError(f"{path}: not a fleet export manifest; remove {out} and export again")
    return data


def _write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    tmp = out / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    os.replace(tmp, out / MANIFEST)
