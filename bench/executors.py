"""``cell bench executors``: the estimation table run here and on Ray with 1, 2, … workers:
wall time of each, the speed-up against here, and whether each table is the local one.

Wall times are measured in this process around the table alone (``start s``: bringing the
Ray instance up, apart). The extrapolation to more workers fits ``T(w) = a + b / w``
(Amdahl: ``a`` the part that does not split, ``b`` the part that does) to the two runs with
the fewest workers and is labelled as such; it assumes workers as fast as this machine's
cores and an object store as close, which a real cluster's network will not give for free.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

from bench.datasets import TouchDataset
from bench.evaluation import Table, estimation_table
from cell.executor import LocalExecutor, RayExecutor

#: the estimation table's columns that are measured wall time, not results
TIME_COLUMNS = ("time median", "time p95")
#: worker counts the note extrapolates to
EXTRAPOLATE_TO = (4, 8, 16)


def result_rows(table: Table) -> list[dict[str, Any]]:
    """The table's rows without the columns that are timings."""
    return [{k: v for k, v in row.items() if k not in TIME_COLUMNS} for row in table.rows]


def amdahl_fit(few: tuple[int, float], more: tuple[int, float]) -> tuple[float, float]:
    """``(a, b)`` of ``T(w) = a + b / w`` through two measured (workers, seconds) points."""
    (w1, t1), (w2, t2) = few, more
    b = (t1 - t2) / (1.0 / w1 - 1.0 / w2)
    return t1 - b / w1, b


def executor_scaling(
    datasets: list[TouchDataset],
    methods: list[str],
    models: list[str],
    workers: Sequence[int],
    address: str | None = None,
    repeats: int = 1,
    progress: Callable[[str], None] | None = None,
) -> Table:
    """One row for the local executor, one per Ray worker count (or one for ``address``);
    wall times are the median of ``repeats`` runs."""
    cols = ["executor", "workers", "runs", "start s", "wall s", "speed-up", "same table"]
    count = sum(len(d.poses) for d in datasets)
    names = ", ".join(d.recipe.name for d in datasets)
    table = Table(f"Executors: estimation of {count} poses ({names}), {', '.join(methods)}",
                  cols)  # fmt: skip

    def timed_tables(executor, label: str) -> tuple[list[Table], float]:
        tables, walls = [], []
        for k in range(repeats):
            if progress:
                progress(f"{label}, run {k + 1} of {repeats}")
            started = time.perf_counter()
            tables.append(estimation_table(datasets, methods, models, "float32", label,
                                           executor=executor)[0])  # fmt: skip
            walls.append(time.perf_counter() - started)
        return tables, statistics.median(walls)

    local_tables, local_s = timed_tables(LocalExecutor(), "local")
    reference = result_rows(local_tables[0])
    table.rows.append({"executor": "local", "workers": 1, "runs": repeats, "start s": 0.0,
                       "wall s": local_s, "speed-up": 1.0,
                       "same table": _same(local_tables, reference)})  # fmt: skip
    timed: list[tuple[int, float]] = []
    for w in [None] if address else workers:
        started = time.perf_counter()
        with RayExecutor(address, w) as ray:
            up = time.perf_counter() - started
            tables, wall = timed_tables(ray, f"ray, {address or f'{w} workers'}")
            cpus = ray.cpus
        table.rows.append({"executor": "ray", "workers": cpus, "runs": repeats, "start s": up,
                           "wall s": wall, "speed-up": local_s / wall,
                           "same table": _same(tables, reference)})  # fmt: skip
        timed.append((cpus, wall))
    table.notes += _notes(timed)
    return table


def _same(tables: list[Table], reference: list[dict[str, Any]]) -> str:
    """``yes`` when every run's results equal the first local run's, else ``NO``."""
    return "yes" if all(result_rows(t) == reference for t in tables) else "NO"


def _notes(timed: list[tuple[int, float]]) -> list[str]:
    notes = ["wall s: the table alone, median of the runs (start s: the Ray instance coming "
             "up); same table: every run's result cells equal to the first local run's, "
             "timings aside."]  # fmt: skip
    points = sorted(dict(timed).items())
    if len(points) < 2:
        return notes
    a, b = amdahl_fit(points[0], points[1])
    guess = ", ".join(f"{w} workers ≈ {a + b / w:.3g} s" for w in EXTRAPOLATE_TO)
    notes.append(
        f"Extrapolated, not measured: T(w) = {a:.1f} + {b:.1f}/w s fitted to the "
        f"{points[0][0]}- and {points[1][0]}-worker runs gives {guess}, for workers as fast "
        "as this machine's cores on a network as close as loopback."
    )
    return notes
