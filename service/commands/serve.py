"""``layertm serve``: run the HTTP conversion service on uvicorn.

uvicorn runs in factory mode (``service.app:create_app``): each worker process builds its own
application, reads its settings from the environment (``LAYERTM_API_KEY``,
``LAYERTM_CPU_THREADS``) and imports USD and MaterialX once at start-up. ``--workers N`` starts
N processes sharing one listening socket (a supervising parent plus N spawned workers, also for
N = 1); the pxr work holds the GIL, so processes, not threads, are what scale across cores. Each
worker gets one BLAS thread.

SIGTERM or Ctrl-C stops accepting connections, lets the requests in flight finish (up to
``--graceful-timeout`` seconds) and exits 0.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import sys

__all__ = ["register", "run"]

LOOPBACK_NAMES = {"localhost"}
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _port(text: str) -> int:
    port = int(text)
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be in [0, 65535], got {port}")
    return port


def _workers(text: str) -> int:
    n = int(text)
    if not 1 <= n <= 64:
        raise argparse.ArgumentTypeError(f"must be in [1, 64], got {n}")
    return n


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the HTTP conversion service (uvicorn)",
        description=(
            "Serve the HTTP API (POST /v1/convert, /v1/lobes, /v1/albedo, /v1/brdf, "
            "/v1/preview; GET "
            "/v1/presets, /healthz, /metrics; docs at /docs). Binds to loopback unless --host "
            "says otherwise. Set LAYERTM_API_KEY to require 'Authorization: Bearer <key>'."
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=_port, default=8000, help="TCP port (default 8000)")
    p.add_argument(
        "--workers",
        type=_workers,
        default=1,
        help="worker processes (default 1; about one per core scales the CPU-bound work)",
    )
    p.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug"],
        help="uvicorn log level (default info)",
    )
    p.add_argument(
        "--access-log",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="log one line per request (default on)",
    )
    p.add_argument(
        "--graceful-timeout",
        type=int,
        default=30,
        metavar="SECONDS",
        help="on SIGTERM, wait at most this long for requests in flight (default 30)",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Start uvicorn and block until it stops; the exit code is uvicorn's (0 after SIGTERM)."""
    import uvicorn
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.supervisors import Multiprocess

    host, port = args.host, args.port
    if not _is_loopback(host):
        print(
            f"layertm serve: binding to {host}, reachable from other machines"
            + ("" if _env_key() else "; no LAYERTM_API_KEY is set, so anyone can call it"),
            file=sys.stderr,
        )
    shown = f"[{host}]" if ":" in host else host
    print(
        f"layertm serve: http://{shown}:{port}  (interactive docs: http://{shown}:{port}/docs)",
        file=sys.stderr,
        flush=True,
    )
    # One BLAS thread per worker: OpenBLAS's default pool busy-waits on every core, so one
    # worker doing a conversion used both cores (130 ms CPU for a 66 ms conversion) and a
    # second worker had nothing left to scale with. The variables must be set before NumPy is
    # imported, hence fresh worker processes (spawned) for any --workers, 1 included; the
    # parent only supervises them (restarts a crashed worker, forwards SIGTERM).
    for var in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    config = uvicorn.Config(
        "service.app:create_app",
        factory=True,
        host=host,
        port=port,
        workers=args.workers,
        lifespan="on",
        log_level=args.log_level,
        access_log=args.access_log,
        timeout_graceful_shutdown=args.graceful_timeout,
    )
    try:
        sock = config.bind_socket()
    except (OSError, SystemExit):  # uvicorn has logged the reason (address in use, ...)
        print(f"layertm serve: cannot listen on {host}:{port}", file=sys.stderr)
        return 1
    supervisor = Multiprocess(config, sockets=[sock])
    # SIGTERM / Ctrl-C: the supervisor asks every worker to stop; each stops accepting, lets
    # its requests in flight finish (up to --graceful-timeout) and exits; then the parent
    # returns here and the command exits 0.
    supervisor.run()
    sock.close()
    if any(p.exitcode == STARTUP_FAILURE for p in supervisor.processes):
        print("layertm serve: a worker failed to start (see the log above)", file=sys.stderr)
        return 3
    return 0


def _env_key() -> bool:
    return bool(os.environ.get("LAYERTM_API_KEY"))
