"""The fleet index: each cycle's summary in its index line, exported incrementally to Parquet
partitioned by cell and month, and asked with SQL (DuckDB) from the export or the folders."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cell.errors import LogError
from cell.logs import fleet
from cell.logs import index as logindex
from cell.logs import sql as fleet_sql
from cell.runner import Runner
from tests.conftest import CONNECTORS, ROOT, SIM_CELL
from tests.helpers import recipe_copy


def _cell_named(folder, name: str):
    path = folder / f"{name}.yaml"
    path.write_text(SIM_CELL.read_text().replace("name: sim", f"name: {name}", 1))
    return path


@pytest.fixture(scope="module")
def fleet_logs(tmp_path_factory):
    """Two cells' folders: cell-a two Lightning successes, cell-b one refused USB-C estimate."""
    base = tmp_path_factory.mktemp("fleet")
    a = Runner(CONNECTORS / "lightning.yaml", _cell_named(base, "cell-a"), seed=2,
               log_dir=base / "logs" / "cell-a")  # fmt: skip
    ok = [a.run_cycle(i) for i in range(2)]
    a.close()
    weak = recipe_copy(base, "usb_c", min_confidence=0.99, retouch_retries=1)
    b = Runner(weak, _cell_named(base, "cell-b"), seed=2, log_dir=base / "logs" / "cell-b")
    failed = b.run_cycle(0)
    b.close()
    return base, ok, failed


def test_a_cycle_s_index_line_carries_its_summary(fleet_logs):
    base, ok, failed = fleet_logs
    entries = logindex.read(base / "logs" / "cell-a")
    s = entries[0]["summary"]
    assert s["cell"] == "cell-a" and s["seed"] == 2 and s["cycle"] == 0
    assert s["estimator"] == "touch2insert" and s["software"].startswith("touch2insert ")
    assert s["confidence"] == pytest.approx(ok[0].estimate["confidence"], abs=1e-4)
    assert s["error_trans_mm"] == pytest.approx(ok[0].error["trans_mm"], abs=1e-5)
    assert s["peak_force_n"] > 0 and s["failure_kind"] == "" and s["retouches"] == 0
    bad = logindex.read(base / "logs" / "cell-b")[0]["summary"]
    assert bad["failure_kind"] == "estimation" and bad["failed_state"] == "estimate"
    assert bad["retouches"] == 1 and bad["peak_force_n"] is None  # never inserted
    assert logindex.verify(base / "logs" / "cell-a") == []  # the summary is signed too


def test_a_log_s_summary_read_from_the_file_matches_the_index_line(fleet_logs):
    from cell.logs.summary import summary_of_log

    base, ok, _ = fleet_logs
    entry = logindex.read(base / "logs" / "cell-a")[1]
    from_log = summary_of_log(base / "logs" / "cell-a" / entry["file"])
    for key in ("cell", "seed", "cycle", "estimator", "software", "failure_kind", "x_mm",
                "theta_deg", "confidence", "ambiguous", "error_trans_mm", "retouches"):  # fmt: skip
        assert from_log[key] == entry["summary"][key], key


def test_the_export_is_partitioned_incremental_and_never_doubles_a_row(fleet_logs, tmp_path):
    import shutil

    base, _, _ = fleet_logs
    base = tmp_path  # a copy: this test adds to the folders
    shutil.copytree(fleet_logs[0] / "logs", base / "logs")
    out = tmp_path / "export"
    first = fleet.export([base / "logs"], out)
    assert (first.folders, first.rows, first.from_logs) == (2, 3, 0)
    cells = sorted(p.name for p in (out / fleet.RUNS).iterdir())
    assert cells == ["cell=cell-a", "cell=cell-b"]
    again = fleet.export([base / "logs"], out)
    assert again.rows == 0 and again.files == 0  # nothing new: nothing read
    # a line added later (an older line without a summary: read from its log) is all that
    # the next export reads
    folder = base / "logs" / "cell-a"
    entry = dict(logindex.read(folder)[0])
    for k in ("seq", "prev", "hash", "mac", "summary"):
        entry.pop(k, None)
    entry["run_id"] += "-copy"
    logindex.append(folder, entry)
    later = fleet.export([base / "logs"], out)
    assert (later.rows, later.from_logs) == (1, 1)
    con = fleet_sql.connect(parquet=out)
    _, rows = fleet_sql.run(con, "SELECT cell, count(*), count(DISTINCT run_id) FROM runs "
                            "GROUP BY cell ORDER BY cell")  # fmt: skip
    assert rows == [("cell-a", 3, 3), ("cell-b", 1, 1)]
    # an export cut short after writing a file but before its manifest: the file is redone
    manifest = json.loads((out / fleet.MANIFEST).read_text())
    before_last = logindex.read(folder)[-2]
    manifest[str(folder.resolve())] = {"seq": before_last["seq"], "hash": before_last["hash"]}
    (out / fleet.MANIFEST).write_text(json.dumps(manifest))
    redo = fleet.export([base / "logs"], out)
    assert (redo.rows, redo.re_exported) == (1, [])
    _, rows = fleet_sql.run(fleet_sql.connect(parquet=out), "SELECT count(*) FROM runs")
    assert rows == [(4,)]
    # a rewritten index (the manifest's last line is not in it): that folder again, whole
    manifest[str(folder.resolve())]["hash"] = "f" * 64
    (out / fleet.MANIFEST).write_text(json.dumps(manifest))
    rewritten = fleet.export([base / "logs"], out)
    assert rewritten.rows == 3 and rewritten.re_exported == [str(folder.resolve())]
    _, rows = fleet_sql.run(fleet_sql.connect(parquet=out), "SELECT count(*) FROM runs")
    assert rows == [(4,)]


def test_named_queries_answer_from_the_export_and_from_the_folders_alike(fleet_logs, tmp_path):
    base, _, _ = fleet_logs
    out = tmp_path / "export"
    fleet.export([base / "logs"], out)
    from_export = fleet_sql.connect(parquet=out)
    from_folders = fleet_sql.connect(log_dirs=[base / "logs"])
    for name, (_, text) in fleet_sql.NAMED.items():
        assert fleet_sql.run(from_export, text) == fleet_sql.run(from_folders, text), name
    _, failures = fleet_sql.run(from_export, fleet_sql.NAMED["failures-by-cause"][1])
    assert [r[1:] for r in failures] == [("cell-b", "estimation", "estimate", 1)]
    _, bands = fleet_sql.run(from_export, fleet_sql.NAMED["confidence-vs-outcome"][1])
    assert sum(r[2] for r in bands) == 3


def test_a_query_duckdb_refuses_or_a_missing_export_is_a_clear_error(fleet_logs, tmp_path):
    base, _, _ = fleet_logs
    with pytest.raises(LogError, match="no exported runs"):
        fleet_sql.connect(parquet=tmp_path / "nothing")
    con = fleet_sql.connect(log_dirs=[base / "logs"])
    with pytest.raises(LogError, match="query refused: .*no_such_column"):
        fleet_sql.run(con, "SELECT no_such_column FROM runs")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / fleet.MANIFEST).write_text("{not json")
    with pytest.raises(LogError, match="not a fleet export manifest"):
        fleet.export([base / "logs"], tmp_path / "bad")


def test_cell_logs_export_and_query_on_the_command_line(fleet_logs, tmp_path):
    base, _, _ = fleet_logs

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "cell.cli", "logs", *map(str, args)],
                              cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip

    done = cli("export", base / "logs", "--parquet", tmp_path / "x")
    assert done.returncode == 0 and "3 new run(s) from 2 log folder(s)" in done.stdout, done
    q = cli("query", "--parquet", tmp_path / "x", "--named", "cycle-time-trend", "--json")
    assert q.returncode == 0, q.stderr
    assert sorted((r["cell"], r["runs"]) for r in json.loads(q.stdout)) == [
        ("cell-a", 2), ("cell-b", 1)]  # fmt: skip
    wrong = cli("query", "--log-dir", base / "logs", "--named", "nope")
    assert wrong.returncode != 0 and "no named query 'nope'" in wrong.stderr


def test_the_fleet_benchmark_generates_signed_runs_and_measures_each_step(tmp_path):
    from bench.fleet import bench_fleet, generate_fleet

    generate_fleet(tmp_path / "gen", 60, 3, seed=5)
    assert sorted(p.name for p in (tmp_path / "gen").iterdir()) == ["cell-00", "cell-01",
                                                                    "cell-02"]  # fmt: skip
    assert all(logindex.verify(tmp_path / "gen" / c, check_files=False) == []
               for c in ("cell-00", "cell-01", "cell-02"))  # fmt: skip
    table = bench_fleet(tmp_path / "bench", runs=300, cells=3, repeats=1, seed=5)
    measures = [r["measure"] for r in table.rows]
    assert measures[0].startswith("cell logs export (all runs")
    assert measures[1] == "cell logs export (incremental: 3 new runs)"
    assert sum(m.startswith("cell logs query --named") for m in measures) == len(fleet_sql.NAMED)
    assert all(r["median_s"] > 0 for r in table.rows)
    assert all(r["peak_rss_mb"] > 20 for r in table.rows if r["peak_rss_mb"] is not None)


def test_a_fleet_replay_on_ray_gives_the_local_table_in_the_same_order(fleet_logs):
    base, _, _ = fleet_logs

    def replay(*extra):
        proc = subprocess.run(
            [sys.executable, "-m", "cell.cli", "replay", str(base / "logs"), "--json", *extra],
            cwd=ROOT, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        rows = [json.loads(line) for line in proc.stdout.splitlines()]
        for r in rows:
            r["replayed"].pop("elapsed_s")  # wall time, the one field that differs
        return rows

    local = replay()
    assert [Path(r["log"]).parent.name for r in local] == ["cell-a", "cell-a", "cell-b"]
    assert all(r["identical"] for r in local)  # the logged estimator, replayed here
    assert replay("--executor", "ray", "--workers", "2") == local
