"""Where a bake's tasks run: in the calling process, on a local Dask cluster, or on an existing
Dask cluster (``scheduler`` address).

:func:`open_engine` chooses. ``workers=1`` runs every task in this process, one after the other
(Dask is not imported). ``workers=None`` (the default) is chosen for the machine: a
``distributed.LocalCluster`` of one single-threaded worker process per CPU when there are two or
more (the fits are Python code holding the GIL: threads would not run them in parallel), else
this process. ``scheduler="tcp://host:8786"`` connects to an existing cluster instead; its
workers need the same layertm installed (they import ``usd_export``).

Every task is a pure function of picklable arguments, so a task lost with a killed worker is
simply run again on another (Dask reschedules the tasks of a lost worker; ``RETRIES`` more
attempts are allowed for tasks that fail outright), and results do not depend on where they ran.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

__all__ = ["RETRIES", "Engine", "InProcess", "OnDask", "open_engine"]

#: Extra attempts of a task that raised (a lost worker's tasks are rescheduled regardless).
RETRIES = 2
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT_S = 20

Progress = Callable[[int, int], None]


class Engine(Protocol):
    """Runs ``fn`` over ``items`` and returns the results in order; ``describe`` says where."""

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any],
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]: ...

    def describe(self) -> str: ...


class InProcess:
    """Runs the tasks here, in order."""

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any],
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        out = []
        for i, item in enumerate(items):
            out.append(fn(item))
            if on_result is not None:
                on_result(i, out[-1])
        return out

    def describe(self) -> str:
        return "in this process"


class OnDask:
    """Runs the tasks on a ``distributed.Client``'s cluster; results come back to the caller
    (the workers need no shared file system)."""

    def __init__(self, client: Any, what: str) -> None:
        self.client = client
        self.what = what

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any],
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        from distributed import as_completed

        if not items:
            return []
        futures = self.client.map(fn, list(items), pure=False, retries=RETRIES)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[Any] = [None] * len(futures)
        for future, result in as_completed(futures, with_results=True):
            i = index[future.key]
            out[i] = result
            if on_result is not None:
                on_result(i, result)
        return out

    def describe(self) -> str:
        return self.what


def default_workers() -> int:
    """Worker processes of the default local cluster: one per CPU this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def open_engine(scheduler: str | None = None, workers: int | None = None) -> Iterator[Engine]:
    """The engine of one bake (module docstring); a local cluster is closed on exit.

    Raises
    ------
    ValueError   ``workers`` < 1.
    OSError      the scheduler cannot be reached within ``CONNECT_TIMEOUT_S`` (the message
                 names the address).
    """
    if workers is not None and workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if scheduler is not None:
        from distributed import Client

        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as e:
            raise OSError(f"scheduler {scheduler}: cannot connect ({e})") from None
        try:
            n = len(client.scheduler_info().get("workers", {}))
            yield OnDask(client, f"on the Dask cluster at {scheduler} ({n} workers)")
        finally:
            client.close()
        return
    n = default_workers() if workers is None else workers
    if n == 1:
        yield InProcess()
        return
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield OnDask(client, f"on a local Dask cluster of {n} worker processes")
