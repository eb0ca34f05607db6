"""The insertion benchmark's cycles as executor tasks (:mod:`cell.executor`).

A cycle is seeded by ``(seed, cycle)`` and starts from the safe height, so cycles cut into
chunks give the outcomes of one pass. Locally (no executor, or ``local``) one runner runs
them all in order as it always did; elsewhere each worker keeps one runner per connector and
estimator and runs its chunks on it, writing logs into the same folder (one machine: the
index's lock orders the lines; a cluster: each node's own folder of that name).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from bench.estimation_tasks import chunks
from cell.executor import Executor, worker_cached

#: chunks per worker CPU (each worker warms one runner up first, so not too many)
CHUNKS_PER_CPU = 2


def insertion_results(
    executor: Executor | None,
    settings: tuple[Path, Path, int, str, Path],
    cycles: int,
    progress: Callable[[], None] | None = None,
) -> list:
    """The :class:`cell.runner.CycleResult` of cycles ``0..cycles-1`` in order; ``settings``
    are the recipe path, cell path, seed, estimator name and log folder."""
    if executor is None or executor.name == "local":
        from cell.runner import Runner

        path, cell_path, seed, name, log_dir = settings
        runner = Runner(path, cell_path, seed=seed, estimator=name, log_dir=log_dir)
        try:
            results = []
            for i in range(cycles):
                results.append(runner.run_cycle(i))
                if progress:
                    progress()
            return results
        finally:
            runner.close()
    parts = chunks(cycles, max(1, int(executor.cpus)) * CHUNKS_PER_CPU)
    done = (lambda i: [progress() for _ in parts[i]]) if progress else None
    return [r for part in executor.map(_cycles_task, settings, parts, done) for r in part]


def _cycles_task(settings: tuple[Path, Path, int, str, Path], cycles: list[int]) -> list:
    from cell.runner import Runner

    path, cell_path, seed, name, log_dir = settings
    runner = worker_cached(("runner", *map(str, settings)),
                           lambda: Runner(path, cell_path, seed=seed, estimator=name,
                                          log_dir=log_dir))  # fmt: skip
    return [runner.run_cycle(i) for i in cycles]
