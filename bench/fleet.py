"""`cell bench logs --cells N`: a fleet's index at scale, exported and asked with SQL.

Generates ``runs`` synthetic, signed index lines with summaries across ``cells`` log folders
(seeded: recipes, outcomes, failure kinds, confidences, cycle times spread over 60 days),
then measures, each command in a fresh process (wall time and its peak RSS, VmHWM):

- ``cell logs export`` of every folder (a first, full export);
- the incremental export after 1 % more runs were appended;
- each named query with ``cell logs query --parquet`` (median of ``repeats``), and the same
  query in-process on an open connection (the engine's share, without Python's start-up);
- today's way to the first named query's answer: ``cell logs ls --failed --json`` on every
  folder (one pass; the grouping by day would still be left to do).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from bench.evaluation import Table

RECIPES = ("usb_c", "lightning", "audio_jack")
FAILURES = (("estimation", "estimate", "estimate: confidence below the recipe's minimum"),
            ("insertion", "stiffness_insert", "stiffness_insert: missed the chamfer"),
            ("force_limit", "stiffness_insert", "stiffness_insert: force limit reached"),
            ("device", "touch", "touch: sensor down"))  # fmt: skip


def generate_fleet(root: Path, runs: int, cells: int, seed: int, first: int = 0) -> None:
    """Append ``runs`` synthetic lines (numbered from ``first``) spread over ``cells`` folders
    ``root/cell-NN``."""
    from cell.logs import index as logindex

    rng = np.random.default_rng(seed + first)
    t0 = datetime(2026, 10, 1, tzinfo=UTC)
    per_cell: dict[int, list] = {}
    for i in range(first, first + runs):
        c = i % cells
        start = t0 + timedelta(seconds=int(i * 52 + rng.integers(0, 9)))  # 100,000 in 60 days
        ok = bool(rng.random() < 0.95)
        kind, state, cause = FAILURES[int(rng.integers(0, len(FAILURES)))] if not ok else (
            "", "", "inserted")  # fmt: skip
        confidence = float(rng.beta(12, 2))
        cycle_s = float(rng.normal(7.5, 0.4))
        summary = {
            "cell": f"cell-{c:02d}", "seed": int(i // cells), "cycle": 0,
            "estimator": "touch2insert", "software": "touch2insert 0.9.0",
            "failure_kind": kind, "failed_state": state,
            "x_mm": round(float(rng.normal(0, 2)), 5), "y_mm": round(float(rng.normal(0, 2)), 5),
            "theta_deg": round(float(rng.uniform(-180, 180)), 4),
            "confidence": round(confidence, 4), "ambiguous": False,
            "error_trans_mm": round(float(rng.gamma(2, 0.03)), 5),
            "error_rot_deg": round(float(rng.gamma(2, 0.2)), 4),
            "cycle_s": round(cycle_s, 4), "estimate_s": round(float(rng.normal(0.6, 0.05)), 4),
            "retouches": int(rng.random() < 0.1),
            "peak_force_n": None if kind in ("estimation", "device") else round(
                float(rng.normal(9, 0.5)), 3),
        }  # fmt: skip
        per_cell.setdefault(c, []).append(
            logindex.new_entry(
                run_id=f"gen-{i:06d}",
                file=f"gen-{i:06d}.mcap",
                sha256="0" * 64,
                recipe=RECIPES[i % len(RECIPES)],
                recipe_hash="0" * 64,
                outcome="success" if ok else "failed",
                cause=cause,
                start=start.isoformat(),
                end=(start + timedelta(seconds=cycle_s)).isoformat(),
                summary=summary,
            )  # fmt: skip
        )
    for c, entries in per_cell.items():
        logindex.append_many(root / f"cell-{c:02d}", entries)


#: runs ``python -m cell.cli ...`` and, at exit, writes the process's peak RSS (VmHWM: its
#: own, not the parent's high-water mark a forked child inherits in ``ru_maxrss``)
_PEAK_WRAPPER = """
import atexit, os, runpy, sys
def _peak():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            open(os.environ["T2I_PEAK_FILE"], "w").write(line.split()[1])
atexit.register(_peak)
sys.argv = ["cell", *sys.argv[1:]]
runpy.run_module("cell.cli", run_name="__main__")
"""


def _measured(args: list[str]) -> tuple[float, float]:
    """(wall s, peak RSS MB) of one fresh process running ``cell`` with ``args`` (its output
    discarded)."""
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".peak") as peak:
        env = {**os.environ, "T2I_PEAK_FILE": peak.name}
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-c", _PEAK_WRAPPER, *args],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"cell {' '.join(args)} exited {proc.returncode}: "
                               f"{proc.stderr[-1500:]}")  # fmt: skip
        return wall, int(Path(peak.name).read_text() or 0) / 1024


def bench_fleet(root: Path, runs: int, cells: int, repeats: int, seed: int) -> Table:
    """Run the benchmark (module doc) in the scratch folder ``root``."""
    from cell.logs import sql as fleet_sql

    cli = ["logs"]
    logs, export = root / "logs", root / "export"
    t0 = time.perf_counter()
    generate_fleet(logs, runs, cells, seed)
    generated_s = time.perf_counter() - t0
    rows = []

    def row(measure: str, n: int, times: list[float], rss: list[float]) -> None:
        rows.append({"measure": measure, "n": n, "median_s": statistics.median(times),
                     "max_s": max(times), "peak_rss_mb": max(rss) if rss else None})  # fmt: skip

    wall, rss = _measured([*cli, "export", str(logs), "--parquet", str(export)])
    row("cell logs export (all runs, first time)", runs, [wall], [rss])
    more = max(1, runs // 100)
    generate_fleet(logs, more, cells, seed, first=runs)
    wall, rss = _measured([*cli, "export", str(logs), "--parquet", str(export)])
    row(f"cell logs export (incremental: {more} new runs)", more, [wall], [rss])
    con = fleet_sql.connect(parquet=export)
    for name, (_, sql) in fleet_sql.NAMED.items():
        measured = [_measured([*cli, "query", "--parquet", str(export), "--named", name,
                               "--json"]) for _ in range(repeats)]  # fmt: skip
        row(f"cell logs query --named {name}", runs + more, [m[0] for m in measured],
            [m[1] for m in measured])  # fmt: skip
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fleet_sql.run(con, sql)
            times.append(time.perf_counter() - t)
        row("  the same, in process (DuckDB only)", runs + more, times, [])
    ls = [_measured([*cli, "ls", "--failed", "--json", "--log-dir", str(folder)])
          for folder in sorted(logs.iterdir())]  # fmt: skip
    rows.append({"measure": f"cell logs ls --failed --json on each of {cells} folders (sum)",
                 "n": runs + more, "median_s": sum(w for w, _ in ls), "max_s": None,
                 "peak_rss_mb": max(r for _, r in ls)})  # fmt: skip
    notes = [
        f"{runs} generated runs (+{more}) across {cells} cells, seed {seed}, generated and "
        f"signed in {generated_s:.1f} s; fresh processes, wall time and peak RSS (VmHWM)",
        f"queries: median and max of {repeats}; `cell logs ls` does not group: the sum is "
        "only the reading",
    ]
    columns = ["measure", "n", "median_s", "max_s", "peak_rss_mb"]
    return Table(f"a fleet's index: {runs} runs across {cells} cells", columns, rows, notes)
