"""SQL over logged cycles with DuckDB: ``cell logs query "SQL"``.

The table is ``runs``, one row per cycle with the fleet export's columns
(:data:`cell.logs.fleet.COLUMNS` plus ``cell`` and ``month``), read either from a fleet's
Parquet export (``--parquet DIR``: DuckDB reads only the partitions a query needs) or from
log folders directly (``--log-dir``: their indexes, read now). :data:`NAMED` are the
questions asked often; ``cell logs query --named NAME`` runs one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cell.errors import LogError
from cell.logs import fleet

#: named queries: name → (what it answers, SQL over ``runs``)
NAMED: dict[str, tuple[str, str]] = {
    "failures-by-cause": (
        "failed cycles per day, cell, failure kind and state",
        "SELECT day, cell, failure_kind, failed_state, count(*) AS failed "
        "FROM runs WHERE outcome <> 'success' "
        "GROUP BY day, cell, failure_kind, failed_state "
        "ORDER BY day, cell, failed DESC, failure_kind, failed_state",
    ),
    "confidence-vs-outcome": (
        "success rate per recipe and confidence band (0.1 wide)",
        "SELECT recipe, floor(confidence * 10) / 10 AS confidence_from, count(*) AS runs, "
        "round(avg(CASE WHEN outcome = 'success' THEN 1 ELSE 0 END), 4) AS success_rate, "
        "round(median(error_trans_mm), 4) AS median_error_mm "
        "FROM runs WHERE confidence IS NOT NULL "
        "GROUP BY recipe, confidence_from ORDER BY recipe, confidence_from",
    ),
    "cycle-time-trend": (
        "cycle time per cell and day: median and p95 (s)",
        "SELECT cell, day, count(*) AS runs, round(median(cycle_s), 3) AS median_cycle_s, "
        "round(quantile_cont(cycle_s, 0.95), 3) AS p95_cycle_s "
        "FROM runs WHERE cycle_s IS NOT NULL GROUP BY cell, day ORDER BY cell, day",
    ),
}


def connect(parquet: Path | None = None, log_dirs: list[Path] | None = None):
    """A DuckDB connection with the view or table ``runs`` (exactly one source given)."""
    import duckdb

    if (parquet is None) == (not log_dirs):
        raise LogError("give either a fleet export (--parquet DIR) or log folders (--log-dir)")
    con = duckdb.connect()
    if parquet is not None:
        files = parquet / fleet.RUNS
        if not any(files.glob("cell=*/month=*/*.parquet")):
            raise LogError(f"{parquet}: no exported runs (cell logs export --parquet {parquet})")
        pattern = str(files / "cell=*" / "month=*" / "*.parquet").replace("'", "''")
        con.execute(
            "CREATE VIEW runs AS SELECT * FROM read_parquet("
            f"'{pattern}', hive_partitioning = true, union_by_name = true, "
            "hive_types = {'cell': VARCHAR, 'month': VARCHAR})"
        )
    else:
        rows = [r for folder in fleet.log_folders(log_dirs) for r in fleet.rows_of_folder(folder)]
        con.register("indexed_runs", fleet.arrow_table(rows))
        con.execute("CREATE TABLE runs AS SELECT * FROM indexed_runs")
        con.unregister("indexed_runs")
    return con


def run(con, sql: str) -> tuple[list[str], list[tuple[Any, ...]]]:
    """Run ``sql``; returns the column names and rows. A query DuckDB refuses raises
    :class:`cell.errors.LogError` with DuckDB's message."""
    import duckdb

    try:
        result = con.execute(sql)
        return [d[0] for d in result.description], result.fetchall()
    except duckdb.Error as exc:
        raise LogError(f"query refused: {exc}") from exc
