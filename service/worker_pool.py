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

The quick slot: with two slots or more, one of them only takes *quick* jobs (the caller says
which: the routes mark a job quick when its estimated cost, ``service.cost``, is under
``Settings.quick_seconds``) and runs at the workers' own priority, while the other slots run at
a lower one (``worker_child.NICENESS``). Without it, worst-case requests held every slot and a
small request either waited its ``queue_seconds`` and was refused, or got a slot and shared the
cores with three worst-case jobs and the machine's other work (a 0.05 s request took 2.6 s at
load average 7-10). With it a small request starts at once unless other small requests hold
the quick slot, and takes the CPU from the worst-case jobs rather than the other way round.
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
    quick_jobs: int = 0


def rss_bytes(pid: int | None = None) -> int:
    """Resident set size of a process (Linux ``/proc``; 0 where unavailable)."""
    try:
        with open(f"/proc/{pid or 'self'}/statm") as f:
            return int(f.read().split()[1]) * _PAGE
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return 0


class _Child:
    """One CPU slot: a child process and the pipe to it; ``quick`` for the quick slot."""

    def __init__(self, ctx: Any, init_args: tuple[Any, ...], quick: bool) -> None:
        parent, child = ctx.Pipe(duplex=True)
        from service.worker_child import NICENESS, QUICK_NICENESS, child_main

        niceness = QUICK_NICENESS if quick else NICENESS
        self.process = ctx.Process(
            target=child_main, args=(child, *init_args, niceness), daemon=True
        )
        self.process.start()
        child.close()
        self.conn: multiprocessing.connection.Connection = parent
        self.rss = 0
        self.quick = quick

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
    quick_slot : bool
        Keep one of the slots (if there are two or more) for quick jobs (``run(quick=True)``).
    """

    def __init__(
        self,
        slots: int,
        queue_max: int,
        queue_seconds: float,
        memory_bytes: int,
        cache_bytes: int,
        quick_slot: bool = True,
    ) -> None:
        self.slots = slots
        self.quick_slots = 1 if quick_slot and slots >= 2 else 0
        self.queue_max = queue_max
        self.queue_seconds = queue_seconds
        self.memory_bytes = memory_bytes
        self.stats = PoolStats()
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(PRELOAD)
        self._init_args = (cache_bytes,)
        self._free: list[_Child] = []  # idle children of the general slots
        self._free_quick: list[_Child] = []  # the quick slot's child, when idle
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
            quick_slot=settings.quick_seconds > 0,
        )

    def start(self) -> None:
        """Start the forkserver (it imports :data:`PRELOAD`) and the children; blocking."""
        with self._start_lock:
            if self._started:
                return
            general = self.slots - self.quick_slots
            self._free.extend(_Child(self._ctx, self._init_args, False) for _ in range(general))
            self._free_quick.extend(
                _Child(self._ctx, self._init_args, True) for _ in range(self.quick_slots)
            )
            self._started = True

    @property
    def waiting(self) -> int:
        return len(self._waiters)

    @property
    def running(self) -> int:
        return self._busy

    def _take(self, quick: bool) -> _Child | None:
        """An idle child this job may use now: the quick slot's for a quick job, else a general
        one unless others wait (they came first; an idle quick child is never owed to them
        unless they are quick, and then it would have been handed over)."""
        if quick and self._free_quick:
            return self._free_quick.pop()
        if self._free and not self._waiters:
            return self._free.pop()
        return None

    async def _acquire(self, quick: bool) -> _Child:
        if self._closed:
            raise Overloaded("the worker is shutting down", 1)
        if not self._started:  # used without the application's lifespan
            await anyio.to_thread.run_sync(self.start)
        child = self._take(quick)
        if child is not None:
            self._busy += 1
            return child
        if len(self._waiters) >= self.queue_max:
            self.stats.refused_full += 1
            raise Overloaded(
                f"all {self.slots} CPU slots are busy and {self.queue_max} requests wait "
                "(limit queue_max)",
                self._retry_after(),
            )
        waiter = _Waiter(quick)
        self._waiters.append(waiter)
        try:
            with anyio.move_on_after(self.queue_seconds):
                await waiter.event.wait()
        except BaseException:  # cancelled (the client went away) while waiting
            if waiter.child is not None:
                await self._release(waiter.child, waiter.child.quick)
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

    async def _release(self, child: _Child | None, quick: bool) -> None:
        """Give a slot back after a job: ``child``, or a fresh child (of the quick slot if
        ``quick``) when the job's child was killed or recycled."""
        with anyio.CancelScope(shield=True):  # also when the request is being cancelled
            if child is None and not self._closed:
                # killed or recycled: a fresh child takes the slot (forked off the event loop)
                child = await anyio.to_thread.run_sync(_Child, self._ctx, self._init_args, quick)
        if self._closed:
            if child is not None:
                child.kill()
            self._busy -= 1
            return
        assert child is not None
        for waiter in self._waiters:  # the first waiter that may use this slot
            if waiter.quick or not child.quick:
                self._waiters.remove(waiter)
                waiter.child = child
                waiter.event.set()
                return
        self._busy -= 1
        (self._free_quick if child.quick else self._free).append(child)

    async def run(
        self,
        fn: Callable[..., Any],
        args: tuple[Any, ...],
        deadline_seconds: float,
        cancel_when: Callable[[], Awaitable[None]] | None = None,
        quick: bool = False,
    ) -> Any:
        """``fn(*args)`` in a child; its result.

        ``quick``: the job is known to be short (estimated under ``Settings.quick_seconds``),
        so it may also run in the quick slot.
        Raises :class:`Overloaded` if it cannot start, :class:`JobKilled` if the deadline passes
        (the child is killed and replaced). If ``cancel_when()`` returns first (the client went
        away), the child is killed and replaced too, and the caller's task is cancelled by the
        caller (``run`` returns ``None``).
        """
        child = await self._acquire(quick)
        start = time.monotonic()
        self.stats.jobs += 1
        self.stats.quick_jobs += child.quick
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
            await self._release(self._recycle(keep), child.quick)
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
            ("layertm_cpu_quick_slots", "gauge", "CPU slots that only take quick jobs.",
             self.quick_slots),
            ("layertm_cpu_slots_busy", "gauge", "CPU slots running a job now.", self._busy),
            ("layertm_cpu_queue", "gauge", "Requests waiting for a CPU slot now.",
             len(self._waiters)),
            ("layertm_cpu_jobs_total", "counter", "Jobs started in a CPU slot.", st.jobs),
            ("layertm_cpu_quick_slot_jobs_total", "counter", "Jobs run in the quick slot.",
             st.quick_jobs),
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
        """Process ids of the idle children."""
        idle = self._free + self._free_quick
        return [c.process.pid for c in idle if c.process.pid is not None]

    @property
    def closed(self) -> bool:
        """True after :meth:`close`: the pool takes no more jobs."""
        return self._closed

    def close(self) -> None:
        """Kill the idle children; busy ones are killed when their job ends."""
        self._closed = True
        for child in self._free + self._free_quick:
            child.kill()
        self._free.clear()
        self._free_quick.clear()


class _Waiter:
    """A job waiting for a slot (a quick job may also take the quick slot's child)."""

    __slots__ = ("child", "event", "quick")

    def __init__(self, quick: bool) -> None:
        self.event = anyio.Event()
        self.child: _Child | None = None
        self.quick = quick


_CANCELLED = object()
_DIED = object()


def _recv(conn: multiprocessing.connection.Connection) -> Any:
    try:
        return conn.recv()
    except (EOFError, OSError):  # the child died (killed by the OOM killer, a crash)
        return _DIED
