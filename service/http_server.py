"""The processes of ``layertm serve``: a supervising parent and N uvicorn workers.

Each worker listens on its own socket bound with ``SO_REUSEPORT``, so that the kernel spreads
the connections over the workers by a hash of the client's address and port. (With one socket
shared by all workers, the worker that waited longest in ``accept`` took most connections:
74-100 % of them went to one of two workers.) The parent only reserves the port (a bound socket
that does not listen, so it receives no connection), starts the workers, restarts one that
crashes and forwards SIGTERM / SIGINT.

Shutdown: on SIGTERM each worker closes its listening socket first (uvicorn's shutdown), so new
connections are refused at once, then lets the requests in flight finish (at most
``graceful_timeout`` s) and exits 0; the parent exits 0 when all workers have.

Slow and idle clients (:class:`GuardedH11Protocol`, uvicorn's h11 protocol with two guards):

* a connection must send a complete request (headers and body) within ``read_timeout`` seconds
  of its start or of the previous answer, else it is closed: a client trickling headers a byte
  a second cannot hold a connection (uvicorn's own keep-alive timeout stops as soon as one byte
  arrives);
* at most ``max_connections`` connections per worker: past it, the connection that has waited
  longest for its request is closed, so a flood of slow connections cannot lock out a health
  probe.

The worker raises its open-file limit to the hard limit, and the log line of a failing
``accept`` ("Too many open files") is written at most once per :data:`LOG_EVERY_SECONDS`.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import multiprocessing
import os
import resource
import signal
import socket
import sys
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = [
    "GuardedH11Protocol",
    "RateLimitFilter",
    "ServeOptions",
    "bind_socket",
    "raise_open_file_limit",
    "supervise",
]

log = logging.getLogger("layertm.service")
#: A repeated log message (same logger and text) is written at most once per this many seconds.
LOG_EVERY_SECONDS = 10.0
#: Exit code of a worker that could not start (uvicorn's).
STARTUP_FAILURE = 3


@dataclass(frozen=True)
class ServeOptions:
    """What every worker needs to start (picklable: sent to spawned worker processes)."""

    host: str
    port: int
    log_level: str = "info"
    access_log: bool = True
    graceful_timeout: int = 30
    read_timeout: float = 5.0
    keep_alive: int = 5
    max_connections: int = 1024
    backlog: int = 2048


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a request read timeout and a per-worker connection cap."""

    read_timeout: float = 5.0
    max_connections: int = 1024
    #: Connections waiting for a complete request, oldest first (one event loop per worker).
    waiting: ClassVar[collections.OrderedDict[GuardedH11Protocol, None]] = (
        collections.OrderedDict()
    )

    _read_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        while len(self.connections) > self.max_connections and self.waiting:
            oldest, _ = self.waiting.popitem(last=False)
            oldest._expire()
        self._arm()

    def _arm(self) -> None:
        self._disarm()
        self._read_timer = self.loop.call_later(self.read_timeout, self._expire)
        self.waiting[self] = None

    def _disarm(self) -> None:
        if self._read_timer is not None:
            self._read_timer.cancel()
            self._read_timer = None
        self.waiting.pop(self, None)

    def _reading(self) -> bool:
        """Whether the client has yet to send (all of) its request: not DONE, nor MUST_CLOSE
        (a complete request with ``Connection: close``)."""
        return self.conn.their_state in (h11.IDLE, h11.SEND_BODY)

    def _expire(self) -> None:
        self._disarm()
        if self._reading() and not self.transport.is_closing():
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if not self._reading():
            self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


class RateLimitFilter(logging.Filter):
    """Drop a log record whose (logger, message) was let through less than ``every`` s ago."""

    def __init__(self, every: float = LOG_EVERY_SECONDS) -> None:
        super().__init__()
        self.every = every
        self._last: dict[tuple[str, str], float] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg)[:200])
        now = time.monotonic()
        if now - self._last.get(key, -self.every) < self.every:
            return False
        if len(self._last) > 1000:
            self._last.clear()
        self._last[key] = now
        return True


def raise_open_file_limit() -> int:
    """Raise this process's open-file limit to its hard limit; returns the new soft limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 16)
    if target > soft:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):  # pragma: no cover - a platform that refuses
            pass
    return soft


def bind_socket(host: str, port: int, listen: bool, backlog: int = 2048) -> socket.socket:
    """A TCP socket bound with ``SO_REUSEPORT`` to ``host:port``; listening if ``listen``."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((host, port))
        if listen:
            sock.listen(backlog)
    except BaseException:
        sock.close()
        raise
    return sock


def _stop_when_orphaned(parent: int) -> None:
    """Drain and exit (SIGTERM to itself) if the supervising parent dies (even by SIGKILL)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)


def _worker_main(opts: ServeOptions) -> None:
    """One worker process: its own listening socket, uvicorn, the application factory."""
    import threading

    import uvicorn

    threading.Thread(target=_stop_when_orphaned, args=(os.getppid(),), daemon=True).start()

    soft = raise_open_file_limit()
    GuardedH11Protocol.read_timeout = opts.read_timeout
    # every connection holds a descriptor; leave room for the CPU slots, pipes and files
    GuardedH11Protocol.max_connections = max(16, min(opts.max_connections, soft - 128))
    sock = bind_socket(opts.host, opts.port, listen=True, backlog=opts.backlog)
    config = uvicorn.Config(
        "service.app:create_app",
        factory=True,
        http=GuardedH11Protocol,
        lifespan="on",
        log_level=opts.log_level,
        access_log=opts.access_log,
        timeout_graceful_shutdown=opts.graceful_timeout,
        timeout_keep_alive=opts.keep_alive,
        h11_max_incomplete_event_size=16 * 1024,
        backlog=opts.backlog,
    )
    limiter = RateLimitFilter()
    for name in ("asyncio", "uvicorn.error"):
        logging.getLogger(name).addFilter(limiter)
    server = uvicorn.Server(config)
    server.run(sockets=[sock])
    if not server.started:
        sys.exit(STARTUP_FAILURE)


def supervise(opts: ServeOptions, workers: int) -> int:
    """Run ``workers`` worker processes until SIGTERM / SIGINT; the exit code.

    0 after a signal (every worker drained and exited), 1 if the port cannot be bound, 3 if a
    worker failed to start.
    """
    try:
        reserve = bind_socket(opts.host, opts.port, listen=False)
    except OSError as e:
        print(f"layertm serve: cannot listen on {opts.host}:{opts.port}: {e}", file=sys.stderr)
        return 1
    opts = ServeOptions(**{**opts.__dict__, "port": reserve.getsockname()[1]})
    ctx = multiprocessing.get_context("spawn")
    procs: list[Any] = []
    stopping = False
    code = 0

    def start() -> Any:
        p = ctx.Process(target=_worker_main, args=(opts,), name="layertm-worker")
        p.start()
        return p

    def stop(signum: int, _frame: Any) -> None:
        nonlocal stopping
        stopping = True
        for p in procs:
            if p.is_alive() and p.pid is not None:
                os.kill(p.pid, signal.SIGTERM)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        procs.extend(start() for _ in range(workers))
        while True:
            time.sleep(0.1)
            if stopping and not any(p.is_alive() for p in procs):
                break
            for i, p in enumerate(procs):
                if p.is_alive() or stopping:
                    continue
                if p.exitcode == STARTUP_FAILURE:
                    code = STARTUP_FAILURE
                    stop(signal.SIGTERM, None)
                    break
                log.warning("worker %s exited with %s: starting another", p.pid, p.exitcode)
                print(f"layertm serve: worker {p.pid} exited ({p.exitcode}); restarting",
                      file=sys.stderr)  # fmt: skip
                procs[i] = start()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        reserve.close()
    return code
