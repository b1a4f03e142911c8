"""The child side of :mod:`service.worker_pool`: the loop one CPU slot's process runs.

The forkserver's preload (``service.worker_pool.PRELOAD``, :mod:`service.worker_preload`)
imports this module and runs :func:`prepare`: the models, the exporters, USD, MaterialX and the
route modules whose functions the jobs name are loaded and warmed up once, so that a child forked
from the forkserver starts with all of them (and shares their pages with its siblings). The
worker process imports this module too (for :func:`child_main`), without :func:`prepare`.
"""

from __future__ import annotations

import os
import signal
from multiprocessing.connection import Connection
from typing import Any

import service.routes  # noqa: F401  (preload: the route modules and everything they import)
import tm_core
import usd_export

__all__ = ["child_main", "library_versions", "prepare"]


#: Scheduling niceness of a general CPU slot: the event loops (health checks, admission,
#: answers) of the workers and the quick slots run first when the cores are busy with
#: computations.
NICENESS = 10
#: Niceness of the quick slot (``service.worker_pool``): the workers' own, so that a small
#: request's job is not starved by the worst-case jobs of the general slots (nor by the other
#: work of a shared machine more than the worker itself is).
QUICK_NICENESS = 0


def prepare() -> None:
    """Load the MaterialX libraries and the USD schema registry and convert one small stack to
    every format (the lazily built tables and registries a first request would pay for)."""
    from service.operations.convert import warm_up

    usd_export.warm_up()
    warm_up()


def library_versions() -> dict[str, str]:
    """``{"usd": "0.26.3", "materialx": "1.39.4"}``: what the CPU slots run (for ``/healthz``)."""
    import MaterialX as mx
    from pxr import Usd

    return {
        "usd": ".".join(str(v) for v in Usd.GetVersion()),
        "materialx": mx.getVersionString(),
    }


def child_main(conn: Connection, cache_bytes: int, niceness: int = NICENESS) -> None:
    """Run jobs ``(fn, args)`` from ``conn`` until it closes; answer ``(fn(*args), rss)``.

    The process first lowers its priority by ``niceness`` (``os.nice``).

    ``fn`` must not raise: the routes' job wrapper (``service.routes._common``) turns every
    exception into a value. Anything that escapes anyway is answered as ``(None, -1)`` and the
    parent treats the child as dead.
    """
    from service.worker_pool import rss_bytes

    # Ctrl-C reaches the whole process group: the worker, not its children, decides what stops
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if niceness:
        os.nice(niceness)
    tm_core.set_cache_budget(cache_bytes)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):  # the worker closed the pipe or exited
            return
        try:
            result: Any = fn(*args)
        except BaseException:
            conn.send((None, -1))
            continue
        conn.send((result, rss_bytes()))
