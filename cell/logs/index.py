"""The tamper-evident log index: ``<log_dir>/index.jsonl``, append-only, hash-chained, signed.

Each line is one finished cycle: run id, start and end (UTC, ISO 8601), recipe name and hash,
outcome and cause, file name, SHA-256 of the finished file, ``seq`` (1, 2, ...), ``prev`` (the
previous line's ``hash``, 64 zeros for the first), ``hash`` (SHA-256 of the line's canonical
JSON without ``hash`` and ``mac``) and ``mac`` (HMAC-SHA256 of ``hash`` under the cell's
signing key). Editing, deleting, inserting or reordering lines breaks the chain; a re-chained
forgery lacks the key. The key and the folder's *anchor* (its last ``seq`` and ``hash``, also
signed) live outside the log folder (:mod:`cell.logs.key`), so deleting the last lines with
their logs is caught too. Appends take an exclusive lock and are fsynced; an append after a
torn or damaged last line terminates it and chains on from the last valid line, so a damaged
index never stops the cell. :func:`repair` rewrites a damaged index, keeping every valid line
and setting the others aside in ``index.rejected.jsonl``.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.errors import LogError
from cell.logs import key as logkey
from cell.logs import topics

INDEX_NAME = "index.jsonl"
REJECTED_NAME = "index.rejected.jsonl"
GENESIS = "0" * 64
#: fields every index line has, all strings but ``seq``
FIELDS = ("run_id", "file", "sha256", "outcome", "prev", "hash")


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def line_hash(entry: dict[str, Any]) -> str:
    body = {k: v for k, v in entry.items() if k not in ("hash", "mac")}
    return hashlib.sha256(
        json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def damage(raw: bytes) -> tuple[dict[str, Any] | None, str]:
    """Parse one index line: (entry, "") if it is whole and well-formed, else (None, why)."""
    try:
        entry = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return None, "not valid JSON (edited or torn)"
    if not isinstance(entry, dict):
        return None, f"not an index entry (a JSON {type(entry).__name__})"
    missing = [k for k in FIELDS if not isinstance(entry.get(k), str)]
    if missing:
        return None, f"not an index entry (no {', '.join(missing)})"
    if not isinstance(entry.get("seq", 0), int) or isinstance(entry.get("seq"), bool):
        return None, "not an index entry (seq is not an integer)"
    name = entry["file"]
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        return None, f"file {name!r} is not a log file name in this folder"
    return entry, ""


def _last_valid(f) -> dict[str, Any] | None:
    """The last well-formed line in the file's tail (64 kB), or None."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(max(0, size - 65536))
    for raw in reversed(f.read().split(b"\n")):
        entry, _ = damage(raw) if raw.strip() else (None, "")
        if entry is not None:
            return entry
    return None


def append(log_dir: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """Append one entry (without ``seq``/``prev``/``hash``/``mac``); returns the written line.

    A torn last line is terminated first (``verify`` reports it, ``repair`` sets it aside);
    the new line chains on from the last valid one, or from the folder's anchor."""
    return append_many(log_dir, [entry])[0]


def append_many(log_dir: Path, entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Append entries in order under one lock and one fsync (an import of many runs), each
    chained and signed as :func:`append` does one; returns the written lines."""
    log_dir.mkdir(parents=True, exist_ok=True)
    path = log_dir / INDEX_NAME
    with open(path, "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            f.seek(0, os.SEEK_END)
            if f.tell():
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    f.write(b"\n")
            last = _last_valid(f)
            try:
                anchor = logkey.read_anchor(log_dir)
            except LogError:  # verify reports a tampered anchor; the run goes on
                anchor = None
            if last is not None:
                seq, prev = int(last.get("seq", 0)), last["hash"]
            elif anchor is not None:
                seq, prev = anchor
            else:
                seq, prev = 0, GENESIS
            lines = []
            for entry in entries:
                seq += 1
                line = dict(entry, seq=seq, prev=prev)
                line["hash"] = prev = line_hash(line)
                line["mac"] = logkey.sign(line["hash"])
                lines.append(line)
            f.seek(0, os.SEEK_END)
            f.write(b"".join((json.dumps(x, sort_keys=True) + "\n").encode() for x in lines))
            f.flush()
            os.fsync(f.fileno())
            if lines:
                logkey.write_anchor(log_dir, lines[-1]["seq"], lines[-1]["hash"])
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
    return lines


def read(log_dir: Path) -> list[dict[str, Any]]:
    """The index's well-formed entries; other lines are skipped (``verify`` reports them)."""
    path = log_dir / INDEX_NAME
    if not path.is_file():
        return []
    out = []
    with open(path, "rb") as f:
        for raw in f:
            entry, _ = damage(raw)
            if entry is not None:
                out.append(entry)
    return out


@dataclass
class Problem:
    """One finding of ``verify``: where, and what is wrong."""

    where: str
    what: str

    def __str__(self) -> str:
        return f"{self.where}: {self.what}"


def _lines(path: Path, problems: list[Problem]) -> list[bytes]:
    if not path.exists():
        problems.append(Problem(str(path), "no index"))
        return []
    if not path.is_file():
        problems.append(Problem(str(path), "not a file"))
        return []
    lines = path.read_bytes().split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        problems.append(Problem(f"{INDEX_NAME} line {len(lines)}", "torn last line (no newline)"))
    return lines


def verify(log_dir: Path, check_files: bool = True) -> list[Problem]:
    """Check the chain, every line's signature, the anchor (truncation), every listed file's
    SHA-256, and unlisted log files."""
    from cell.logs import pruned as ledger

    path = log_dir / INDEX_NAME
    problems: list[Problem] = []
    prev: str | None = GENESIS
    seq = 0
    listed = set()
    gone = ledger.read(log_dir) if check_files else {}
    for no, raw in enumerate(_lines(path, problems), 1):
        where = f"{INDEX_NAME} line {no}"
        entry, why = damage(raw)
        if entry is None:
            problems.append(Problem(where, why))
            prev = None
            continue
        if entry["hash"] != line_hash(entry):
            problems.append(
                Problem(where, f"edited (run {entry['run_id']}: hash does not match its content)")
            )
        elif not logkey.verify(entry["hash"], entry.get("mac")):
            problems.append(
                Problem(where, f"not signed by this cell's key (run {entry['run_id']}: forged?)")
            )
        if prev is not None and entry["prev"] != prev:
            problems.append(
                Problem(where, "chain broken: a line before it was deleted, inserted or reordered")
            )
        prev, seq = entry["hash"], int(entry.get("seq", seq + 1))
        name = entry["file"]
        listed.add(name)
        if check_files:
            f_path = log_dir / name
            pruned = gone.get(name, {}).get("sha256") == entry["sha256"]
            if not f_path.is_file() and not pruned:
                problems.append(Problem(where, f"log {name} is missing (deleted)"))
            elif not f_path.is_file():
                pass  # removed by the retention, as its signed ledger line says
            elif file_sha256(f_path) != entry["sha256"]:
                problems.append(Problem(where, f"log {name} was modified (SHA-256 differs)"))
    problems += _check_anchor(log_dir, seq, prev)
    for f_path in sorted(log_dir.glob("*.mcap")):
        if f_path.name not in listed:
            problems.append(
                Problem(
                    f_path.name,
                    "log file not in the index (added, its index line was removed, or the "
                    "writer stopped before indexing it: `cell logs repair` indexes it)",
                )
            )
    for f_path in sorted(log_dir.glob("*.mcap.part")):
        problems.append(
            Problem(f_path.name, "interrupted log, not indexed (see `cell logs repair`)")
        )
    return problems


def _check_anchor(log_dir: Path, seq: int, last_hash: str | None) -> list[Problem]:
    try:
        anchor = logkey.read_anchor(log_dir)
    except LogError as exc:
        return [Problem("anchor", str(exc))]
    if anchor is None:
        return (
            [Problem("anchor", f"no signed anchor for this folder in {logkey.key_dir()}")]
            if seq
            else []
        )
    a_seq, a_hash = anchor
    if a_seq > seq:
        return [Problem(INDEX_NAME, f"truncated: {a_seq - seq} line(s) missing at the end")]
    if a_seq == seq and last_hash is not None and a_hash != last_hash:
        return [Problem(INDEX_NAME, "last line differs from the signed anchor (replaced)")]
    if a_seq < seq:
        return [Problem(INDEX_NAME, f"{seq - a_seq} line(s) past the signed anchor (added)")]
    return []


def new_entry(
    *,
    run_id: str,
    file: str,
    sha256: str,
    recipe: str,
    outcome: str,
    cause: str,
    recipe_hash: str = "",
    start: str = "",
    end: str = "",
    summary: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One index entry as :func:`append` takes it (it adds ``seq``, ``prev``, ``hash`` and
    ``mac``): the one place the fields are named. ``start``/``end`` are ISO times ("" when
    unknown, as for a repaired log); ``summary`` is the run's :mod:`cell.logs.summary` record
    (absent in lines written before it existed, and in repaired ones)."""
    extra = {} if summary is None else {"summary": summary}
    return {
        "run_id": run_id,
        "start": start,
        "end": end,
        "recipe": recipe,
        "recipe_hash": recipe_hash,
        "outcome": outcome,
        "cause": cause,
        "file": file,
        "sha256": sha256,
        **extra,
    }


def entry_of_file(path: Path, **fields: Any) -> dict[str, Any]:
    """:func:`new_entry` for the log file ``path`` (its name and SHA-256 filled in)."""
    return new_entry(file=path.name, sha256=file_sha256(path), **fields)


def entry_for(path: Path) -> dict[str, Any] | None:
    """The index entry of a log file, if its folder has an index that lists it."""
    for entry in read(path.parent):
        if entry.get("file") == path.name:
            return entry
    return None


def entry_from_log(path: Path) -> dict[str, Any]:
    """An index entry for a complete log file, from its own metadata and outcome (for a log
    whose writer stopped between the rename and the index line)."""
    from cell.logs.read import read_log

    log = read_log(path, topics=[topics.OUTCOME], with_attachments=False)
    run = log.run()
    outcomes = [m.json() for m in log.topic(topics.OUTCOME)]
    last = outcomes[-1] if outcomes and isinstance(outcomes[-1], dict) else {}
    return entry_of_file(
        path,
        run_id=str(run.get("run_id", path.name.removesuffix(".mcap"))),
        recipe=str(run.get("recipe", "")),
        recipe_hash=str(run.get("recipe_hash", "")),
        outcome=str(last.get("outcome", "interrupted")),
        cause=str(last.get("cause", "no outcome logged")),
    )


@dataclass
class RepairReport:
    kept: int
    rejected: list[str]
    indexed: list[str]


def repair(log_dir: Path, adopt_unsigned: bool = False) -> RepairReport:
    """Rewrite a damaged index: keep every valid line (re-chained and re-signed, in order), set
    the others aside in ``index.rejected.jsonl`` with their line number and why, and index
    complete logs no line lists. The new index replaces the old one atomically.

    A line with no signature at all (written before indexes were signed) is kept only with
    ``adopt_unsigned``: signing it vouches for it, which only its operator can decide."""
    path = log_dir / INDEX_NAME
    problems: list[Problem] = []
    kept: list[dict[str, Any]] = []
    rejected: list[str] = []
    for no, raw in enumerate(_lines(path, []) if path.exists() else [], 1):
        entry, why = damage(raw)
        if entry is not None and entry["hash"] != line_hash(entry):
            entry, why = None, "edited (hash does not match its content)"
        adopted = adopt_unsigned and entry is not None and "mac" not in entry
        signed = entry is not None and logkey.verify(entry["hash"], entry.get("mac"))
        if entry is not None and not (signed or adopted):
            entry, why = None, "not signed by this cell's key"
        if entry is None:
            if raw.strip():
                rejected.append(f"line {no}: {why}")
                rec = {"line": no, "why": why, "raw": raw.decode("utf-8", "replace")}
                with open(log_dir / REJECTED_NAME, "a") as f:
                    f.write(json.dumps(rec) + "\n")
            continue
        kept.append({k: v for k, v in entry.items() if k not in ("seq", "prev", "hash", "mac")})
    listed = {e["file"] for e in kept}
    indexed = []
    for f_path in sorted(log_dir.glob("*.mcap")):
        if f_path.name not in listed:
            try:
                kept.append(entry_from_log(f_path))
                indexed.append(f_path.name)
            except LogError as exc:
                problems.append(Problem(f_path.name, str(exc)))
    tmp = path.with_name(INDEX_NAME + ".tmp")
    prev, lines = GENESIS, []
    for seq, entry in enumerate(kept, 1):
        line = dict(entry, seq=seq, prev=prev)
        line["hash"] = line_hash(line)
        line["mac"] = logkey.sign(line["hash"])
        lines.append(json.dumps(line, sort_keys=True) + "\n")
        prev = line["hash"]
    with open(tmp, "w") as f:
        f.writelines(lines)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    logkey.write_anchor(log_dir, len(kept), prev)
    return RepairReport(len(kept) - len(indexed), rejected, indexed)
