"""Log retention: old logs go, failed cycles' last; size budgets; the index keeps every line
and a pruned log verifies as pruned, never as missing; a forged ledger line excuses nothing."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta

import pytest

from cell.logs import index as logindex
from cell.logs import pruned as ledger
from cell.logs.query import select
from cell.logs.retention import RetentionError, RetentionPolicy, plan, prune

NOW = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)


def _folder(tmp_path, ages_and_outcomes, size: int = 1000):
    """A log folder with one indexed fake log per (age in days, outcome)."""
    for i, (age, outcome) in enumerate(ages_and_outcomes):
        path = tmp_path / f"run{i}.mcap"
        path.write_bytes(bytes([i % 256]) * size)
        start = (NOW - timedelta(days=age)).isoformat()
        cause = "" if outcome == "success" else "estimate: x"
        entry = logindex.entry_of_file(path, run_id=f"run{i}", start=start, end=start,
                                       recipe="usb_c", recipe_hash="h", outcome=outcome,
                                       cause=cause)  # fmt: skip
        logindex.append(tmp_path, entry)
    return tmp_path


def test_old_successes_go_first_and_failed_logs_are_kept_longer(tmp_path):
    folder = _folder(tmp_path, [(40, "success"), (40, "failed"), (100, "failed"), (1, "success")])
    report = prune(folder, RetentionPolicy(max_age_days=30, keep_failed_days=90), now=NOW)
    assert sorted(f for f, _ in report.removed) == ["run0.mcap", "run2.mcap"]
    assert sorted(p.name for p in folder.glob("*.mcap")) == ["run1.mcap", "run3.mcap"]
    assert report.kept == 2 and report.freed_bytes == 2000


def test_a_size_budget_removes_the_oldest_successes_before_any_failure(tmp_path):
    folder = _folder(tmp_path, [(5, "failed"), (4, "success"), (3, "success"), (2, "success")])
    report = prune(folder, RetentionPolicy(max_total_mb=0.0025), now=NOW)  # room for 2 logs
    assert [f for f, _ in report.removed] == ["run1.mcap", "run2.mcap"]
    assert all(r.startswith("size:") for _, r in report.removed)


def test_the_index_keeps_every_line_and_verifies_pruned_logs_as_pruned(tmp_path):
    folder = _folder(tmp_path, [(40, "success"), (1, "success")])
    prune(folder, RetentionPolicy(max_age_days=30), now=NOW)
    assert len(logindex.read(folder)) == 2
    assert logindex.verify(folder) == []
    rows = select(folder)
    assert "pruned" in rows[0] and "pruned" not in rows[1]
    assert rows[0]["pruned"]["reason"].startswith("age:")


def test_a_forged_ledger_line_does_not_excuse_a_deleted_log(tmp_path):
    folder = _folder(tmp_path, [(1, "success")])
    (folder / "run0.mcap").unlink()
    forged = {"file": "run0.mcap", "sha256": logindex.read(folder)[0]["sha256"],
              "reason": "trust me", "pruned_at": NOW.isoformat(), "mac": "00" * 32}  # fmt: skip
    (folder / ledger.PRUNED_NAME).write_text(json.dumps(forged) + "\n")
    problems = logindex.verify(folder)
    assert [p.what for p in problems] == ["log run0.mcap is missing (deleted)"]


def test_a_dry_run_removes_nothing_and_says_what_would_go(tmp_path):
    folder = _folder(tmp_path, [(40, "success")])
    report = prune(folder, RetentionPolicy(max_age_days=30), dry_run=True, now=NOW)
    assert [f for f, _ in report.removed] == ["run0.mcap"] and (folder / "run0.mcap").exists()
    assert plan(folder, RetentionPolicy(max_age_days=30), now=NOW)  # still to do


@pytest.mark.parametrize(
    "policy, match",
    [({"max_age_days": 0}, "max_age_days must be a finite number above 0"),
     ({"max_total_mb": float("inf")}, "max_total_mb must be a finite"),
     ({"max_age_days": 30, "keep_failed_days": 7}, "failed cycles are kept at least as long"),
     ({}, "no limit given")],
)  # fmt: skip
def test_an_absurd_policy_is_refused_naming_the_setting(policy, match):
    with pytest.raises(RetentionError, match=match):
        RetentionPolicy(**policy)
