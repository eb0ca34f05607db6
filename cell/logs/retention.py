"""Log retention by age and size: which finished, indexed logs to remove so a cell's log
folder stays within its disk budget, failed cycles kept longest.

Rules, in order: a successful cycle's log older than ``max_age_days`` goes; a failed cycle's
older than ``keep_failed_days`` goes; then, while the remaining logs exceed ``max_total_mb``,
the oldest successful ones go, then the oldest failed ones. Every removal is recorded in the
signed ledger of :mod:`cell.logs.pruned` first, so the index keeps every line and lists the
log as pruned. Interrupted ``.part`` logs and files the index does not list are never touched
(`cell logs repair` is their tool).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cell.errors import CellError
from cell.logs import index as logindex
from cell.logs import pruned as ledger


class RetentionError(CellError):
    """A retention policy that is not one (names the setting)."""


@dataclass(frozen=True)
class RetentionPolicy:
    """Ages in days, sizes in MB (10⁶ bytes); None: no limit of that kind."""

    max_age_days: float | None = None
    keep_failed_days: float | None = None
    max_total_mb: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_age_days", "keep_failed_days", "max_total_mb"):
            value = getattr(self, name)
            if value is not None and (not math.isfinite(value) or value <= 0):
                raise RetentionError(f"{name} must be a finite number above 0, not {value}")
        age, failed = self.max_age_days, self.keep_failed_days
        if age is not None and failed is not None and failed < age:
            raise RetentionError(
                f"keep_failed_days {failed} is below max_age_days {age}: failed cycles are "
                "kept at least as long as successful ones"
            )
        if age is None and failed is None and self.max_total_mb is None:
            raise RetentionError("no limit given: set an age, a failed-log age or a size")


@dataclass
class PruneReport:
    """What a prune removed (or, dry, would remove): (file, reason) pairs, bytes freed, and
    what remains."""

    removed: list[tuple[str, str]] = field(default_factory=list)
    freed_bytes: int = 0
    kept: int = 0
    kept_bytes: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {"removed": [{"file": f, "reason": r} for f, r in self.removed],
                "freed_mb": self.freed_bytes / 1e6, "kept": self.kept,
                "kept_mb": self.kept_bytes / 1e6}  # fmt: skip


def _started(entry: dict[str, Any]) -> datetime:
    try:
        t = datetime.fromisoformat(str(entry.get("start") or entry.get("end")))
    except ValueError:
        return datetime.now(UTC)  # an unreadable stamp is kept (treated as new)
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def plan(
    log_dir: Path, policy: RetentionPolicy, now: datetime | None = None
) -> list[tuple[dict, str]]:
    """The index entries to prune, oldest first, each with its reason."""
    now = now or datetime.now(UTC)
    gone = ledger.read(log_dir)
    live = [e for e in logindex.read(log_dir)
            if e["file"] not in gone and (log_dir / e["file"]).is_file()]  # fmt: skip
    live.sort(key=_started)
    chosen: list[tuple[dict, str]] = []
    rest = []
    for e in live:
        age_days = (now - _started(e)).total_seconds() / 86400
        failed = e.get("outcome") != "success"
        limit = policy.keep_failed_days if failed else policy.max_age_days
        if limit is not None and age_days > limit:
            kind = "failed" if failed else "successful"
            chosen.append((e, f"age: a {kind} cycle's log older than {limit:g} days"))
        else:
            rest.append(e)
    if policy.max_total_mb is not None:
        sizes = {e["file"]: (log_dir / e["file"]).stat().st_size for e in rest}
        total = sum(sizes.values())
        budget = policy.max_total_mb * 1e6
        order = [e for e in rest if e.get("outcome") == "success"] + [
            e for e in rest if e.get("outcome") != "success"
        ]
        for e in order:
            if total <= budget:
                break
            chosen.append((e, f"size: the logs exceed {policy.max_total_mb:g} MB"))
            total -= sizes[e["file"]]
    return chosen


def prune(log_dir: Path, policy: RetentionPolicy, dry_run: bool = False,
          now: datetime | None = None) -> PruneReport:  # fmt: skip
    """Remove what :func:`plan` chose, each recorded in the ledger before it is deleted."""
    report = PruneReport()
    stamp = (now or datetime.now(UTC)).isoformat()
    for entry, reason in plan(log_dir, policy, now):
        path = log_dir / entry["file"]
        size = path.stat().st_size
        if not dry_run:
            ledger.record(log_dir, entry["file"], entry["sha256"], reason, stamp)
            path.unlink()
        report.removed.append((entry["file"], reason))
        report.freed_bytes += size
    gone = ledger.read(log_dir)
    for e in logindex.read(log_dir):
        path = log_dir / e["file"]
        if e["file"] not in gone and path.is_file() and e["file"] not in dict(report.removed):
            report.kept += 1
            report.kept_bytes += path.stat().st_size
    return report
