"""Where a benchmark's independent tasks run: here, one after another (``local``, the default
and as fast as before), or as tasks on a Ray cluster (``ray``).

An executor maps a module-level function ``fn(shared, item)`` over ``items`` and returns the
results **in the items' order**, whatever order they finished in, so a table built from them
is the same either way. ``shared`` (datasets, settings) goes to Ray's object store once and
every task reads it from there; with Ray, each worker process builds what is expensive to
build (estimators, models) once and keeps it (:func:`worker_cached`).

Ray (``ray.init``): without ``address`` a local instance is started on this machine, on
loopback, with ``num_cpus`` workers (default: every core) and no dashboard; with
``address`` (``ray://host:10001`` or ``host:6379``) the commands run on that cluster, whose
workers must have this package installed at the same version.
"""

from __future__ import annotations

import abc
import logging
import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

EXECUTORS = ("local", "ray")

_WORKER_CACHE: dict[Any, Any] = {}


def worker_cached(key: Any, build: Callable[[], Any]) -> Any:
    """``build()`` once per process for ``key`` (a Ray worker runs many tasks)."""
    if key not in _WORKER_CACHE:
        _WORKER_CACHE[key] = build()
    return _WORKER_CACHE[key]


class Executor(abc.ABC):
    """Runs ``fn(shared, item)`` for every item; results in the items' order."""

    name: str = ""

    @abc.abstractmethod
    def map(
        self,
        fn: Callable[[Any, Any], Any],
        shared: Any,
        items: Sequence[Any],
        done: Callable[[int], None] | None = None,
    ) -> list[Any]:
        """The results of ``fn(shared, item)`` in ``items``' order; ``done(i)`` is called as
        item ``i`` finishes (progress)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the executor's resources."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(Executor):
    """In this process, in order."""

    name = "local"
    cpus = 1

    def map(self, fn, shared, items, done=None):
        out = []
        for i, item in enumerate(items):
            out.append(fn(shared, item))
            if done is not None:
                done(i)
        return out


class RayExecutor(Executor):
    """Tasks on a Ray cluster (module doc)."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        import ray

        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            options: dict[str, Any] = {
                "log_to_driver": False,
                "include_dashboard": False,
                "logging_level": logging.WARNING,  # no "Started a local Ray instance" line
            }
            with warnings.catch_warnings():
                # Ray's fork is followed by exec (its raylet), which JAX's warning does not know
                warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
                if address:
                    ray.init(address=address, **options)
                else:
                    ray.init(num_cpus=num_cpus, _node_ip_address="127.0.0.1",
                             **options, **_workers_at_this_process_priority())  # fmt: skip
        self._task = ray.remote(_run_task)
        #: the CPUs the cluster offers (how finely work is worth splitting)
        self.cpus = int(ray.cluster_resources().get("CPU", 1))

    def map(self, fn, shared, items, done=None):
        ray = self._ray
        shared_ref = ray.put(shared)
        refs = [self._task.remote(fn, shared_ref, item) for item in items]
        position = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            if done is not None:
                done(position[finished[0]])
        return ray.get(refs)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()


def _workers_at_this_process_priority() -> dict[str, Any]:
    """``ray.init`` options that run a local instance's workers at this process's niceness
    (Ray's ``worker_niceness`` is added to it; its default is 15), unless the user set
    ``RAY_worker_niceness``. The workers do all of the work while this process waits for
    them; niced, any other process on the machine starves them, and a simulated cell's
    states, judged on the wall clock too, then time out."""
    if "RAY_worker_niceness" in os.environ:
        return {}
    return {"_system_config": {"worker_niceness": 0}}


def _run_task(fn, shared, item):
    return fn(shared, item)


def make_executor(name: str, address: str | None = None, num_cpus: int | None = None) -> Executor:
    """The executor called ``name`` (``local`` or ``ray``)."""
    if name == "local":
        if address:
            raise ValueError("--address is for --executor ray")
        return LocalExecutor()
    if name == "ray":
        try:
            return RayExecutor(address, num_cpus)
        except ImportError as exc:
            raise ValueError(f"--executor ray needs ray installed ({exc})") from exc
    raise ValueError(f"no executor {name!r}: choose one of {', '.join(EXECUTORS)}")
