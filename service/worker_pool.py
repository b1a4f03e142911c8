"""Killable CPU slots: each request's CPU-bound work runs in a child process of the worker.

Pure-NumPy work in a thread cannot be interrupted, so abandoned or overlong work would keep a CPU
busy to the end (measured before this module: eight cold 64-layer ``/v1/lobes`` requests whose
clients hung up after 0.3 s still computed for 4.5-9.6 s each). Here every CPU slot is a child
process; a job whose client goes away, or which passes its deadline, is stopped by killing its
child (SIGKILL: within milliseconds, whatever it computes), and a fresh child takes the slot.

Children are forked from a ``forkserver`` whose process has imported tm_core, USD and MaterialX
once (:data:`PRELOAD`), so a replacement child is ready in ~10 ms and shares those pages. The
jobs are plain picklable calls (module-level functions and their arguments); the child sends
back the result and its resident memory. A child over its memory budget after a job is
replaced, so a worker's memory stays under ``slots x memory_bytes`` plus its own.

Admission control: at most ``slots`` jobs run at once; at most ``queue_max`` wait for a slot,
each for at most ``queue_seconds``; beyond either, :class:`Overloaded` (the routes answer 503
with ``Retry-After``), so that a queue never grows without bound and a request waits at most
``queue_seconds`` before it starts or is refused.
"""

from __future__ import annotations

import collections
import logging
import multiprocessing
import multiprocessing.connection
import os
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import anyio
import anyio.to_thread

from service.settings import Settings

__all__ = ["PRELOAD", "CpuPool", "InternalError", "JobKilled", "Overloaded", "PoolStats"]

log = logging.getLogger("layertm.service")

#: Modules the forkserver imports once, so that every child starts with them loaded.
PRELOAD = ["service.worker_preload"]
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


class Overloaded(Exception):
    """No CPU slot free and the queue full, or the wait for a slot over ``queue_seconds``."""

    def __init__(self, why: str, retry_after: int) -> None:
        super().__init__(why)
        self.retry_after = retry_after


class JobKilled(Exception):
    """The job's child was killed: its deadline passed (``reason == "deadline"``) or its
    child died by itself (``"died"``)."""

    def __init__(self, reason: str, seconds: float) -> None:
        super().__init__(f"{reason} after {seconds:.1f} s")
        self.reason = reason
        self.seconds = seconds


class InternalError(RuntimeError):
    """An unexpected exception inside a job (its traceback text): a bug, answered 500."""


@dataclass
class PoolStats:
    """Counters of one pool (for tests, metrics and the load script)."""

    jobs: int = 0
    killed_deadline: int = 0
    killed_disconnect: int = 0
    recycled_memory: int = 0
    died: int = 0
    refused_full: int = 0
    refused_wait: int = 0
    max_child_rss: int = 0


def rss_bytes(pid: int | None = None) -> int:
    """Resident set size of a process (Linux ``/proc``; 0 where unavailable)."""
    try:
        with open(f"/proc/{pid or 'self'}/statm") as f:
            return int(f.read().split()[1]) * _PAGE
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return 0


class _Child:
    """One CPU slot: a child process and the pipe to it."""

    def __init__(self, ctx: Any, init_args: tuple[Any, ...]) -> None:
        parent, child = ctx.Pipe(duplex=True)
        from service.worker_child import child_main

        self.process = ctx.Process(target=child_main, args=(child, *init_args), daemon=True)
        self.process.start()
        child.close()
        self.conn: multiprocessing.connection.Connection = parent
        self.rss = 0

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=5)
        self.conn.close()


class CpuPool:
    """``slots`` child processes that run picklable jobs, with a bounded queue in front.

    Parameters
    ----------
    slots : int
        Jobs run at once (one child each).
    queue_max : int
        Jobs that may wait for a slot; one more is refused at once (:class:`Overloaded`).
    queue_seconds : float
        Longest wait for a slot before the job is refused (:class:`Overloaded`).
    memory_bytes : int
        A child whose resident memory is over this after a job is replaced by a fresh one.
    cache_bytes : int
        Byte budget of tm_core's caches in each child (``tm_core.set_cache_budget``).
    """

    def __init__(
        self,
        slots: int,
        queue_max: int,
        queue_seconds: float,
        memory_bytes: int,
        cache_bytes: int,
    ) -> None:
        self.slots = slots
        self.queue_max = queue_max
        self.queue_seconds = queue_seconds
        self.memory_bytes = memory_bytes
        self.stats = PoolStats()
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(PRELOAD)
        self._init_args = (cache_bytes,)
        self._free: list[_Child] = []
        self._busy = 0
        self._waiters: collections.deque[_Waiter] = collections.deque()
        self._closed = False
        self._started = False
        self._start_lock = threading.Lock()

    @classmethod
    def from_settings(cls, settings: Settings) -> CpuPool:
        """The pool a worker with ``settings`` runs (children not started yet)."""
        return cls(
            slots=settings.cpu_threads,
            queue_max=settings.queue_max,
            queue_seconds=settings.queue_seconds,
            memory_bytes=settings.slot_memory_bytes,
            cache_bytes=settings.cache_bytes,
        )

    def start(self) -> None:
        """Start the forkserver (it imports :data:`PRELOAD`) and the children; blocking."""
        with self._start_lock:
            if self._started:
                return
            self._free.extend(_Child(self._ctx, self._init_args) for _ in range(self.slots))
            self._started = True

    @property
    def waiting(self) -> int:
        return len(self._waiters)

    @property
    def running(self) -> int:
        return self._busy

    async def _acquire(self) -> _Child:
        if self._closed:
            raise Overloaded("the worker is shutting down", 1)
        if not self._started:  # used without the application's lifespan
            await anyio.to_thread.run_sync(self.start)
        if self._free and not self._waiters:
            self._busy += 1
            return self._free.pop()
        if len(self._waiters) >= self.queue_max:
            self.stats.refused_full += 1
            raise Overloaded(
                f"all {self.slots} CPU slots are busy and {self.queue_max} requests wait "
                "(limit queue_max)",
                self._retry_after(),
            )
        waiter = _Waiter()
        self._waiters.append(waiter)
        try:
            with anyio.move_on_after(self.queue_seconds):
                await waiter.event.wait()
        except BaseException:  # cancelled (the client went away) while waiting
            if waiter.child is not None:
                await self._release(waiter.child)
            else:
                self._waiters.remove(waiter)
            raise
        if waiter.child is None:
            self._waiters.remove(waiter)
            self.stats.refused_wait += 1
            raise Overloaded(
                f"no CPU slot became free within {self.queue_seconds:g} s (limit queue_seconds)",
                self._retry_after(),
            )
        return waiter.child  # handed over by _release: _busy already counts it

    def _retry_after(self) -> int:
        return max(1, round(self.queue_seconds * (1 + len(self._waiters) / self.slots)))

    async def _release(self, child: _Child | None) -> None:
        with anyio.CancelScope(shield=True):  # also when the request is being cancelled
            if child is None and not self._closed:
                # killed or recycled: a fresh child takes the slot (forked off the event loop)
                child = await anyio.to_thread.run_sync(_Child, self._ctx, self._init_args)
        if self._closed:
            if child is not None:
                child.kill()
            self._busy -= 1
            return
        assert child is not None
        if self._waiters:
            waiter = self._waiters.popleft()
            waiter.child = child
            waiter.event.set()
            return
        self._busy -= 1
        self._free.append(child)

    async def run(
        self,
        fn: Callable[..., Any],
        args: tuple[Any, ...],
        deadline_seconds: float,
        cancel_when: Callable[[], Awaitable[None]] | None = None,
    ) -> Any:
        """``fn(*args)`` in a child; its result.

        Raises :class:`Overloaded` if it cannot start, :class:`JobKilled` if the deadline passes
        (the child is killed and replaced). If ``cancel_when()`` returns first (the client went
        away), the child is killed and replaced too, and the caller's task is cancelled by the
        caller (``run`` returns ``None``).
        """
        child = await self._acquire()
        start = time.monotonic()
        self.stats.jobs += 1
        outcome: list[Any] = []
        keep: _Child | None = None
        try:
            child.conn.send((fn, args))
            async with anyio.create_task_group() as tg:

                async def wait_result() -> None:
                    with anyio.move_on_after(deadline_seconds):
                        await anyio.wait_readable(child.conn.fileno())
                        outcome.append(await anyio.to_thread.run_sync(_recv, child.conn))
                    tg.cancel_scope.cancel()

                async def wait_cancel() -> None:
                    assert cancel_when is not None
                    await cancel_when()
                    outcome.append(_CANCELLED)
                    tg.cancel_scope.cancel()

                tg.start_soon(wait_result)
                if cancel_when is not None:
                    tg.start_soon(wait_cancel)
        finally:
            if outcome and outcome[0] is not _CANCELLED and outcome[0] is not _DIED:
                keep = child
                child.rss = outcome[0][1]
            else:
                with anyio.CancelScope(shield=True):
                    await anyio.to_thread.run_sync(child.kill)
            await self._release(self._recycle(keep))
        elapsed = time.monotonic() - start
        if not outcome:
            self.stats.killed_deadline += 1
            raise JobKilled("deadline", elapsed)
        if outcome[0] is _CANCELLED:
            self.stats.killed_disconnect += 1
            return None
        if outcome[0] is _DIED:
            self.stats.died += 1
            raise JobKilled("died", elapsed)
        result, child_rss = outcome[0]
        if keep is not None and child_rss < 0:  # the job raised past its wrapper
            raise InternalError("a CPU job raised an exception its wrapper did not catch")
        return result

    def _recycle(self, child: _Child | None) -> _Child | None:
        if child is None:
            return None
        self.stats.max_child_rss = max(self.stats.max_child_rss, child.rss)
        if child.rss > self.memory_bytes:
            log.info("CPU child %s at %d MB: replaced", child.process.pid, child.rss >> 20)
            self.stats.recycled_memory += 1
            child.kill()
            return None
        return child

    def metrics_text(self) -> str:
        """The slots' gauges and counters, Prometheus text exposition (``/metrics``)."""
        st = self.stats
        rows = [
            ("layertm_cpu_slots", "gauge", "CPU slots (child processes) of this worker.",
             self.slots),
            ("layertm_cpu_slots_busy", "gauge", "CPU slots running a job now.", self._busy),
            ("layertm_cpu_queue", "gauge", "Requests waiting for a CPU slot now.",
             len(self._waiters)),
            ("layertm_cpu_jobs_total", "counter", "Jobs started in a CPU slot.", st.jobs),
            ("layertm_cpu_killed_deadline_total", "counter",
             "Jobs killed at request_seconds.", st.killed_deadline),
            ("layertm_cpu_killed_disconnect_total", "counter",
             "Jobs killed because their client went away.", st.killed_disconnect),
            ("layertm_cpu_refused_total", "counter", "Requests refused (503): queue full or "
             "wait over queue_seconds.", st.refused_full + st.refused_wait),
            ("layertm_cpu_recycled_memory_total", "counter",
             "CPU slot processes replaced for their memory budget.", st.recycled_memory),
            ("layertm_cpu_slot_max_rss_bytes", "gauge",
             "Largest resident memory a CPU slot reported after a job.", st.max_child_rss),
        ]  # fmt: skip
        out = []
        for name, kind, text, value in rows:
            out += [f"# HELP {name} {text}", f"# TYPE {name} {kind}", f"{name} {value}"]
        return "\n".join(out) + "\n"

    def child_pids(self) -> list[int]:
        return [c.process.pid for c in self._free if c.process.pid is not None]

    @property
    def closed(self) -> bool:
        """True after :meth:`close`: the pool takes no more jobs."""
        return self._closed

    def close(self) -> None:
        """Kill the idle children; busy ones are killed when their job ends."""
        self._closed = True
        for child in self._free:
            child.kill()
        self._free.clear()


class _Waiter:
    __slots__ = ("child", "event")

    def __init__(self) -> None:
        self.event = anyio.Event()
        self.child: _Child | None = None


_CANCELLED = object()
_DIED = object()


def _recv(conn: multiprocessing.connection.Connection) -> Any:
    try:
        return conn.recv()
    except (EOFError, OSError):  # the child died (killed by the OOM killer, a crash)
        return _DIED
