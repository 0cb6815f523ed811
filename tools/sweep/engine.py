"""Dask distributed as the engine of sweeps and `reproduce`: a cluster, tasks out, results back.

By default a `LocalCluster` of one single-threaded worker process per core on this machine;
`scheduler="tcp://host:8786"` uses an existing cluster unchanged (its workers must be able to
import wheelleg, and see the terrain files and the --keep-logs folder at the same paths). A worker
that dies mid-task is replaced and the task rescheduled by Dask itself, up to `allowed_failures`
times (tools/sweep/sweep.toml); after that the task's outcome is Dask's `KilledWorker` error,
which the caller records like any other failure.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from tools.errors import UsageError
from tools.sweep.settings import settings


class Engine:
    """A Dask client on a local or given cluster; use as a context manager."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise UsageError(f"--workers must be at least 1 (got {workers})")
        if scheduler is not None and workers is not None:
            raise UsageError("--workers applies to the local cluster only, not with --scheduler")
        self._scheduler = scheduler
        self._workers = workers
        self._cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> Engine:
        import dask
        from distributed import Client, LocalCluster

        s = settings()
        if self._scheduler is None:
            n = self._workers or os.cpu_count() or 1
            with dask.config.set({"distributed.scheduler.allowed-failures": s.allowed_failures}):
                self._cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=s.threads_per_worker,
                    processes=True,
                    dashboard_address=":0",  # any free port: several clusters may share a host
                    silence_logs=logging.ERROR,
                )
            self.client = Client(self._cluster)
        else:
            try:
                self.client = Client(self._scheduler, timeout=10)
            except (OSError, TimeoutError, ValueError) as e:
                raise UsageError(f"--scheduler {self._scheduler}: cannot connect: {e}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def map_unordered(
        self, fn: Callable[..., Any], items: Iterable[Any], *args: Any, **kwargs: Any
    ) -> Iterator[tuple[int, Any, BaseException | None]]:
        """Run `fn(item, *args, **kwargs)` for every item; yield (position, result, error) as each
        finishes. `error` is set (and result None) when the task could not be completed."""
        from distributed import as_completed

        items = list(items)
        retries = settings().retries
        futures = {
            self.client.submit(fn, item, *args, pure=False, retries=retries, **kwargs): i
            for i, item in enumerate(items)
        }
        try:
            for fut in as_completed(futures):
                i = futures[fut]
                if fut.status == "finished":
                    yield i, fut.result(), None
                else:
                    yield i, None, fut.exception()
                fut.release()
        finally:
            for fut in futures:
                if not fut.done():
                    fut.cancel()


def run_all(
    fn: Callable[..., Any],
    items: Iterable[Any],
    *args: Any,
    scheduler: str | None = None,
    workers: int | None = None,
    on_done: Callable[[int], None] | None = None,
    **kwargs: Any,
) -> list[Any]:
    """`[fn(item, ...) for item in items]` on the engine, in order; the first task error raises."""
    items = list(items)
    out: list[Any] = [None] * len(items)
    with Engine(scheduler, workers) as eng:
        for i, res, err in eng.map_unordered(fn, items, *args, **kwargs):
            if err is not None:
                raise err
            out[i] = res
            if on_done:
                on_done(i)
    return out
