"""Queries over a log folder's index: listing with filters, and per-recipe statistics."""

from __future__ import annotations

import re
import statistics
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from cell.failures import cause_category
from cell.logs import index as logindex


def _time(text: object) -> datetime | None:
    """An index line's ISO 8601 time, None when it is empty or not a time (a damaged line)."""
    try:
        return datetime.fromisoformat(text) if isinstance(text, str) and text else None
    except ValueError:
        return None


_RELATIVE = re.compile(r"^(\d+)\s*(m|h|d|w)$")
_UNITS = {"m": "minutes", "h": "hours", "d": "days", "w": "weeks"}


def parse_since(text: str, now: datetime | None = None) -> datetime:
    """A ``--since`` value as an aware time: an ISO 8601 date or time (local time when it has
    no zone), ``today`` or ``yesterday`` (local midnight), or an age such as ``12h``, ``7d``,
    ``2w``, ``30m``. Raises ValueError naming what is accepted."""
    now = now or datetime.now().astimezone()
    word = text.strip().lower()
    midnight = now.replace(hour=0, minute=0, second=0, microsecond=0)
    if word == "today":
        return midnight
    if word == "yesterday":
        return midnight - timedelta(days=1)
    if m := _RELATIVE.match(word):
        return now - timedelta(**{_UNITS[m.group(2)]: int(m.group(1))})
    try:
        cutoff = datetime.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(
            f"--since {text!r} is not a time: give an ISO date or time (2026-12-01, "
            "2026-12-01T08:00), today, yesterday, or an age (30m, 12h, 7d, 2w)"
        ) from None
    return cutoff if cutoff.tzinfo is not None else cutoff.replace(tzinfo=now.tzinfo)


def select(
    log_dir: Path, failed: bool = False, recipe: str | None = None, since: str | None = None
) -> list[dict[str, Any]]:
    """Index entries filtered by outcome, recipe and start time (``parse_since``, inclusive);
    an entry whose log the retention removed has ``pruned`` set (its ledger line)."""
    from cell.logs import pruned as ledger

    gone = ledger.read(log_dir)
    rows = [dict(r, pruned=gone[r["file"]]) if r["file"] in gone else r
            for r in logindex.read(log_dir)]  # fmt: skip
    if failed:
        rows = [r for r in rows if r.get("outcome") != "success"]
    if recipe:
        rows = [r for r in rows if r.get("recipe") == recipe]
    if since:
        cutoff = parse_since(since)
        rows = [r for r in rows if (t := _time(r.get("start"))) is not None and t >= cutoff]
    return rows


def stats(log_dir: Path) -> dict[str, dict[str, Any]]:
    """Per recipe: runs, success rate, failure causes (by state and first words), median cycle."""
    out: dict[str, dict[str, Any]] = {}
    for r in logindex.read(log_dir):
        s = out.setdefault(r.get("recipe", "?"), {"runs": 0, "ok": 0, "causes": {}, "cycle": []})
        s["runs"] += 1
        if r.get("outcome") == "success":
            s["ok"] += 1
        else:
            c = cause_category(str(r.get("cause", "")))
            s["causes"][c] = s["causes"].get(c, 0) + 1
        start, end = _time(r.get("start")), _time(r.get("end"))
        if start is not None and end is not None and (start.tzinfo is None) == (end.tzinfo is None):
            s["cycle"].append((end - start).total_seconds())
    for s in out.values():
        s["success_rate"] = s["ok"] / s["runs"]
        s["median_cycle_s"] = statistics.median(s["cycle"]) if s["cycle"] else None
        del s["cycle"], s["ok"]
    return out
