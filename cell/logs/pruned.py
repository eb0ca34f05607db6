"""The ledger of pruned logs: ``<log_dir>/pruned.jsonl``, one signed line per log file the
retention removed (file, its SHA-256 from the index, when, why), so the index never loses a
line: a listed log that is gone is *pruned*, not *missing*, when the ledger says so with this
cell's signature. A line is written and fsynced before its file is removed."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from cell.logs import key as logkey

PRUNED_NAME = "pruned.jsonl"


def _digest(line: dict[str, Any]) -> str:
    body = {k: v for k, v in line.items() if k != "mac"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def record(log_dir: Path, file: str, sha256: str, reason: str, at: str) -> None:
    """Append the signed line of one pruned file (fsynced before the caller deletes it)."""
    line = {"file": file, "sha256": sha256, "reason": reason, "pruned_at": at}
    line["mac"] = logkey.sign(_digest(line))
    with open(log_dir / PRUNED_NAME, "ab") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            f.write((json.dumps(line, sort_keys=True) + "\n").encode())
            f.flush()
            os.fsync(f.fileno())
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def read(log_dir: Path) -> dict[str, dict[str, Any]]:
    """File name → its ledger line, for the lines this cell signed (others are ignored: a
    forged line cannot excuse a deleted log)."""
    path = log_dir / PRUNED_NAME
    if not path.exists():
        return {}
    out: dict[str, dict[str, Any]] = {}
    for raw in path.read_bytes().splitlines():
        try:
            line = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(line, dict) and logkey.verify(_digest(line), line.get("mac")):
            out[str(line.get("file"))] = line
    return out
