"""What `cell serve` must not lose: jobs, per-part results and the counters derived from them,
in one SQLite database (WAL journal, full sync: a committed row survives a SIGKILL and a power
cut).

A part is written twice: *begun* (job, part number and the run id its log will carry) before
its cycle runs, *finished* (outcome, cause, estimate, error, cycle time, log file) after its
log is indexed. A part begun but never finished was interrupted (a crash mid-cycle): on
restart, :meth:`ProductionStore.reconcile` finishes it from the log index if its log made it
there, and otherwise marks it interrupted, so the job redoes it and the counters always equal
the logs in the index. Counters are computed from the rows, never kept apart from them.

Times are UTC ISO 8601 strings; durations seconds.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cell.errors import CellError
from cell.failures import cause_category

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recipe TEXT NOT NULL,
    quantity INTEGER NOT NULL CHECK (quantity > 0),
    state TEXT NOT NULL,            -- stored, running, ended, aborted
    created TEXT NOT NULL,
    started TEXT,
    ended TEXT,
    reason TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS parts (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL REFERENCES jobs(id),
    part INTEGER NOT NULL,
    run_id TEXT NOT NULL UNIQUE,
    mode TEXT NOT NULL,
    status TEXT NOT NULL,           -- running, done, interrupted
    outcome TEXT NOT NULL DEFAULT '',
    cause TEXT NOT NULL DEFAULT '',
    failure_kind TEXT NOT NULL DEFAULT '',
    estimate TEXT,                  -- JSON
    error TEXT,                     -- JSON
    cycle_s REAL,
    log TEXT NOT NULL DEFAULT '',
    begun TEXT NOT NULL,
    finished TEXT
);
CREATE INDEX IF NOT EXISTS parts_job ON parts(job_id, status);
CREATE TABLE IF NOT EXISTS commands (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    who TEXT NOT NULL,
    command TEXT NOT NULL,
    result TEXT NOT NULL            -- the state entered, or "refused: <why>"
);
CREATE TABLE IF NOT EXISTS states (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    state TEXT NOT NULL,
    mode TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT ''
);
"""

JOB_STATES = ("stored", "running", "ended", "aborted")


class StoreError(CellError):
    """A job or part the store cannot accept (names the job and what is wrong)."""


@dataclass(frozen=True)
class Job:
    """A stored job: ``quantity`` parts of ``recipe``; ``done`` parts finished so far."""

    id: int
    recipe: str
    quantity: int
    state: str
    done: int
    created: str
    reason: str = ""

    @property
    def remaining(self) -> int:
        return max(0, self.quantity - self.done)

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "recipe": self.recipe,
            "quantity": self.quantity,
            "state": self.state,
            "done": self.done,
            "remaining": self.remaining,
            "created": self.created,
            "reason": self.reason,
        }


def _now() -> str:
    return datetime.now(UTC).isoformat()


class ProductionStore:
    """The service's database at ``path``; one connection shared by the service's threads
    behind a lock (writes are small and rare: a few per part)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            self._db.row_factory = sqlite3.Row
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not a usable production database ({exc})") from exc

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _write(self, sql: str, args: Iterable[Any] = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._db.execute(sql, tuple(args))

    def _rows(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, tuple(args)).fetchall()

    # ------------------------------------------------------------------ jobs

    def add_job(self, recipe: str, quantity: int) -> Job:
        """Store a job of ``quantity`` parts of the recipe named ``recipe``."""
        if not isinstance(quantity, int) or isinstance(quantity, bool) or quantity < 1:
            raise StoreError(f"job quantity must be a whole number of parts ≥ 1, not {quantity!r}")
        if quantity > 1_000_000:
            raise StoreError(f"job quantity {quantity} is absurd (more than 1,000,000 parts)")
        cur = self._write(
            "INSERT INTO jobs (recipe, quantity, state, created) VALUES (?, ?, 'stored', ?)",
            (recipe, quantity, _now()),
        )
        return self.job(int(cur.lastrowid))

    def job(self, job_id: int) -> Job:
        rows = self._rows(
            "SELECT j.*, (SELECT COUNT(*) FROM parts p WHERE p.job_id = j.id AND "
            "p.status = 'done') AS done FROM jobs j WHERE j.id = ?",
            (job_id,),
        )
        if not rows:
            raise StoreError(f"no job {job_id}")
        r = rows[0]
        return Job(r["id"], r["recipe"], r["quantity"], r["state"], r["done"], r["created"],
                   r["reason"])  # fmt: skip

    def jobs(self, states: Iterable[str] = JOB_STATES, limit: int = 100) -> list[Job]:
        """The newest ``limit`` jobs in ``states``, oldest first."""
        states = tuple(states)
        marks = ",".join("?" * len(states))
        ids = self._rows(
            f"SELECT id FROM jobs WHERE state IN ({marks}) ORDER BY id DESC LIMIT ?",
            (*states, limit),
        )
        return [self.job(r["id"]) for r in reversed(ids)]

    def next_job(self) -> Job | None:
        """The job to run: one left running (by a crash or a stop), else the oldest stored."""
        for state in ("running", "stored"):
            rows = self._rows("SELECT id FROM jobs WHERE state = ? ORDER BY id LIMIT 1", (state,))
            if rows:
                return self.job(rows[0]["id"])
        return None

    def set_job_state(self, job_id: int, state: str, reason: str = "") -> Job:
        if state not in JOB_STATES:
            raise StoreError(f"job state {state!r} is not one of {JOB_STATES}")
        stamp = {"running": "started", "ended": "ended", "aborted": "ended"}.get(state)
        extra = f", {stamp} = COALESCE({stamp}, ?)" if stamp else ""
        args = (state, reason, *([_now()] if stamp else []), job_id)
        self._write(f"UPDATE jobs SET state = ?, reason = ?{extra} WHERE id = ?", args)
        return self.job(job_id)

    # ------------------------------------------------------------------ commands

    def record_command(self, who: str, command: str, result: str) -> None:
        """Append a command given (OPC UA, the page): who, what, and what came of it."""
        self._write("INSERT INTO commands (at, who, command, result) VALUES (?, ?, ?, ?)",
                    (_now(), who, command, result))  # fmt: skip

    def commands(self, limit: int = 100) -> list[dict[str, Any]]:
        """The newest ``limit`` commands, newest first."""
        rows = self._rows("SELECT * FROM commands ORDER BY id DESC LIMIT ?", (limit,))
        return [dict(r) for r in rows]

    # ------------------------------------------------------------------ state history

    def record_state(self, state: str, mode: str, reason: str = "", at: str | None = None) -> None:
        """Append a PackML state the machine entered (the shift report's availability)."""
        self._write("INSERT INTO states (at, state, mode, reason) VALUES (?, ?, ?, ?)",
                    (at or _now(), state, mode, reason))  # fmt: skip

    def states_since(self, since: str | None = None) -> list[dict[str, Any]]:
        """The states entered since ``since`` (ISO time), oldest first, with the one in force
        at ``since`` first (so the time from ``since`` is accounted to it)."""
        before = self._rows("SELECT * FROM states WHERE at < ? ORDER BY id DESC LIMIT 1",
                            (since or "",))  # fmt: skip
        rows = self._rows("SELECT * FROM states WHERE at >= ? ORDER BY id", (since or "",))
        return [dict(r) for r in [*before, *rows]]

    # ------------------------------------------------------------------ parts

    def begin_part(self, job: Job, run_id: str, mode: str) -> int:
        """Record that the job's next part starts with the log ``run_id``; its part number."""
        part = job.done + 1
        try:
            self._write(
                "INSERT INTO parts (job_id, part, run_id, mode, status, begun) "
                "VALUES (?, ?, ?, ?, 'running', ?)",
                (job.id, part, run_id, mode, _now()),
            )
        except sqlite3.IntegrityError as exc:
            raise StoreError(f"job {job.id} part {part}: run id {run_id} is taken") from exc
        return part

    def finish_part(self, run_id: str, result: dict[str, Any]) -> None:
        """Record a part's result (a :meth:`cell.runner.CycleResult.as_json` dict)."""
        self._write(
            "UPDATE parts SET status = 'done', outcome = ?, cause = ?, failure_kind = ?, "
            "estimate = ?, error = ?, cycle_s = ?, log = ?, finished = ? WHERE run_id = ?",
            (
                result["outcome"],
                result.get("cause", ""),
                result.get("failure_kind", ""),
                json.dumps(result.get("estimate")),
                json.dumps(result.get("error")),
                result.get("cycle_s"),
                Path(result.get("log") or "").name,
                _now(),
                run_id,
            ),
        )

    def interrupt_part(self, run_id: str) -> None:
        """A part whose cycle did not finish (its cycle raised): the job redoes it."""
        self._write("UPDATE parts SET status = 'interrupted', finished = ? WHERE run_id = ? "
                    "AND status = 'running'", (_now(), run_id))  # fmt: skip

    def reconcile(self, indexed: dict[str, dict[str, Any]]) -> tuple[int, int]:
        """Settle parts a crash left running: finished from their index entry (``indexed``:
        run id → index line) or marked interrupted; (finished, interrupted) counts."""
        finished = interrupted = 0
        for row in self._rows("SELECT run_id FROM parts WHERE status = 'running'"):
            entry = indexed.get(row["run_id"])
            if entry is None:
                self.interrupt_part(row["run_id"])
                interrupted += 1
                continue
            self.finish_part(
                row["run_id"],
                {"outcome": entry.get("outcome", ""), "cause": entry.get("cause", ""),
                 "log": entry.get("file", "")},
            )  # fmt: skip
            finished += 1
        return finished, interrupted

    def results(self, limit: int = 20, job_id: int | None = None) -> list[dict[str, Any]]:
        """The newest ``limit`` finished parts, newest first."""
        where, args = ("AND job_id = ?", (job_id,)) if job_id is not None else ("", ())
        rows = self._rows(
            f"SELECT * FROM parts WHERE status = 'done' {where} ORDER BY id DESC LIMIT ?",
            (*args, limit),
        )
        return [_part_dict(r) for r in rows]

    def part(self, run_id: str) -> dict[str, Any] | None:
        """The finished part whose log has ``run_id``, or None."""
        rows = self._rows("SELECT * FROM parts WHERE run_id = ? AND status = 'done'", (run_id,))
        return _part_dict(rows[0]) if rows else None

    def counters(self, since: str | None = None, mode: str = "Production") -> dict[str, Any]:
        """PackML admin tags from the finished parts of ``mode`` (since ``since``, an ISO
        time): produced, good, failed, failed by failure kind and by cause category."""
        rows = self._rows(
            "SELECT outcome, cause, failure_kind FROM parts WHERE status = 'done' AND mode = ? "
            "AND finished >= ?",
            (mode, since or ""),
        )
        failed = [r for r in rows if r["outcome"] != "success"]
        by_kind: dict[str, int] = {}
        by_cause: dict[str, int] = {}
        for r in failed:
            kind = r["failure_kind"] or "unknown"
            by_kind[kind] = by_kind.get(kind, 0) + 1
            cat = cause_category(r["cause"])
            by_cause[cat] = by_cause.get(cat, 0) + 1
        return {
            "produced": len(rows),
            "good": len(rows) - len(failed),
            "failed": len(failed),
            "failed_by_kind": dict(sorted(by_kind.items(), key=lambda kv: -kv[1])),
            "failed_by_cause": dict(sorted(by_cause.items(), key=lambda kv: -kv[1])),
        }

    def parts_since(self, since: str | None = None) -> list[dict[str, Any]]:
        """Every finished part since ``since`` (ISO time), oldest first (the shift report)."""
        rows = self._rows(
            "SELECT * FROM parts WHERE status = 'done' AND finished >= ? ORDER BY id",
            (since or "",),
        )
        return [_part_dict(r) for r in rows]


def _part_dict(r: sqlite3.Row) -> dict[str, Any]:
    return {
        "job_id": r["job_id"],
        "part": r["part"],
        "run_id": r["run_id"],
        "mode": r["mode"],
        "outcome": r["outcome"],
        "cause": r["cause"],
        "failure_kind": r["failure_kind"],
        "estimate": json.loads(r["estimate"]) if r["estimate"] else None,
        "error": json.loads(r["error"]) if r["error"] else None,
        "cycle_s": r["cycle_s"],
        "log": r["log"],
        "begun": r["begun"],
        "finished": r["finished"],
    }
