"""The estimation benchmark's work as executor tasks (:mod:`cell.executor`).

Locally (no executor, or ``local``) each row is computed as it always was: one pass over the
dataset in this process. Elsewhere, a single-touch method's poses are split into chunks,
one task each (a pose's frames and noise depend only on its index, so a chunk's errors are
those of the same poses in one pass); a re-touch row is one task per dataset (its re-touch
renders are seeded per round over the poses re-touched, so they stay in one pass). Each
worker builds the estimators once and keeps them; errors come back in pose order.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cell.executor import Executor, worker_cached

#: chunks per worker CPU for a single-touch row (smaller chunks balance better, cost more)
CHUNKS_PER_CPU = 4


def _local(executor: Executor | None) -> bool:
    return executor is None or executor.name == "local"


def single_touch_errors(
    executor: Executor | None,
    ds,
    name: str,
    fn: Callable,
    settings: tuple[list[str], str],
    advance: Callable[[], None],
) -> list:
    """The errors of method ``name`` (``fn`` here; rebuilt from ``settings``, the gradient
    models and precision, on a worker) over the dataset's poses, in pose order."""
    from bench.evaluation import estimation_errors

    if _local(executor):
        return estimation_errors(ds, fn, ds.recipe.symmetry, advance)
    pieces = chunks(len(ds.poses), _cpus(executor) * CHUNKS_PER_CPU)
    parts = executor.map(_single_touch_task, (ds, name, *settings), pieces,
                         lambda i: [advance() for _ in pieces[i]])  # fmt: skip
    return [e for part in parts for e in part]


def retouch_errors(executor: Executor | None, ds, model: str, precision: str,
                   advance: Callable[[], None]) -> tuple[list, int]:  # fmt: skip
    """touch2insert with ``model`` as the cell runs it (re-touches included) on the dataset."""
    from bench.evaluation import retouched_errors, t2i_estimator

    if _local(executor):
        return retouched_errors(ds, t2i_estimator(ds.recipe, model, precision), advance)
    (result,) = executor.map(_retouch_task, (ds, precision), [model],
                             lambda _i: [advance() for _ in ds.poses])  # fmt: skip
    return result


def _single_touch_task(shared: tuple, indices: list[int]) -> list:
    from bench.evaluation import estimation_errors, estimation_methods

    ds, name, models, precision = shared
    key = ("methods", ds.recipe.content_hash(), tuple(models), precision)
    methods = worker_cached(key, lambda: estimation_methods(ds.recipe, models, precision))
    return estimation_errors(ds, methods[name], ds.recipe.symmetry, indices=indices)


def _retouch_task(shared: tuple, model: str) -> tuple[list, int]:
    from bench.evaluation import retouched_errors, t2i_estimator

    ds, precision = shared
    return retouched_errors(ds, t2i_estimator(ds.recipe, model, precision))


def _cpus(executor: Any) -> int:
    return max(1, int(getattr(executor, "cpus", 1)))


def chunks(n: int, count: int) -> list[list[int]]:
    """``range(n)`` cut into at most ``count`` consecutive chunks of near-equal size."""
    count = max(1, min(count, n))
    size, extra = divmod(n, count)
    out, start = [], 0
    for k in range(count):
        stop = start + size + (k < extra)
        out.append(list(range(start, stop)))
        start = stop
    return [c for c in out if c]
