"""The tamper-evident log index: ``<log_dir>/index.jsonl``, append-only, hash-chained.

Each line is one finished cycle: run id, start and end (UTC, ISO 8601), recipe name and hash,
outcome and cause, file name, SHA-256 of the finished file, ``prev`` (the previous line's
``hash``, 64 zeros for the first) and ``hash`` (SHA-256 of the line's canonical JSON without
``hash``). Editing, deleting, inserting or reordering lines breaks the chain; editing,
deleting or adding a log file breaks its SHA-256 or its listing. Appends take an exclusive
lock and are fsynced.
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

INDEX_NAME = "index.jsonl"
GENESIS = "0" * 64


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def line_hash(entry: dict[str, Any]) -> str:
    body = {k: v for k, v in entry.items() if k != "hash"}
    return hashlib.sha256(
        json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def _last_hash(f) -> str:
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size == 0:
        return GENESIS
    f.seek(max(0, size - 65536))
    tail = f.read().splitlines()
    for raw in reversed(tail):
        if raw.strip():
            try:
                return json.loads(raw)["hash"]
            except (ValueError, KeyError) as exc:
                raise LogError(
                    f"index's last line is damaged ({exc}); run `cell logs verify`"
                ) from exc
    return GENESIS


def append(log_dir: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """Append one entry (without ``prev``/``hash``) to the index; returns the written line."""
    log_dir.mkdir(parents=True, exist_ok=True)
    path = log_dir / INDEX_NAME
    with open(path, "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            line = dict(entry, prev=_last_hash(f))
            line["hash"] = line_hash(line)
            f.seek(0, os.SEEK_END)
            f.write((json.dumps(line, sort_keys=True) + "\n").encode())
            f.flush()
            os.fsync(f.fileno())
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
    return line


def read(log_dir: Path) -> list[dict[str, Any]]:
    """The index's entries; lines that do not parse are skipped (``verify`` reports them)."""
    path = log_dir / INDEX_NAME
    if not path.exists():
        return []
    out = []
    with open(path, "rb") as f:
        for raw in f:
            try:
                out.append(json.loads(raw))
            except ValueError:
                continue
    return out


@dataclass
class Problem:
    """One finding of ``verify``: where, and what is wrong."""

    where: str
    what: str

    def __str__(self) -> str:
        return f"{self.where}: {self.what}"


def verify(log_dir: Path, check_files: bool = True) -> list[Problem]:
    """Check the hash chain, every listed file's SHA-256, and unlisted log files."""
    path = log_dir / INDEX_NAME
    problems: list[Problem] = []
    prev = GENESIS
    listed = set()
    if not path.exists():
        problems.append(Problem(str(path), "no index"))
    with open(path, "rb") if path.exists() else open(os.devnull, "rb") as f:
        lines = f.read().split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        problems.append(Problem(f"{INDEX_NAME} line {len(lines)}", "torn last line (no newline)"))
    for no, raw in enumerate(lines, 1):
        where = f"{INDEX_NAME} line {no}"
        try:
            entry = json.loads(raw)
        except ValueError:
            problems.append(Problem(where, "not valid JSON (edited or torn)"))
            prev = None
            continue
        if entry.get("hash") != line_hash(entry):
            problems.append(
                Problem(
                    where,
                    f"edited (run {entry.get('run_id', '?')}: hash does not match its content)",
                )
            )
        if prev is not None and entry.get("prev") != prev:
            problems.append(
                Problem(where, "chain broken: a line before it was deleted, inserted or reordered")
            )
        prev = entry.get("hash")
        name = entry.get("file", "")
        listed.add(name)
        if check_files:
            f_path = log_dir / name
            if not f_path.exists():
                problems.append(Problem(where, f"log {name} is missing (deleted)"))
            elif file_sha256(f_path) != entry.get("sha256"):
                problems.append(Problem(where, f"log {name} was modified (SHA-256 differs)"))
    for f_path in sorted(log_dir.glob("*.mcap")):
        if f_path.name not in listed:
            problems.append(
                Problem(
                    f_path.name, "log file not in the index (added, or its index line was removed)"
                )
            )
    for f_path in sorted(log_dir.glob("*.mcap.part")):
        problems.append(
            Problem(f_path.name, "interrupted log, not indexed (see `cell logs repair`)")
        )
    return problems


def entry_for(path: Path) -> dict[str, Any] | None:
    """The index entry of a log file, if its folder has an index that lists it."""
    for entry in read(path.parent):
        if entry.get("file") == path.name:
            return entry
    return None
