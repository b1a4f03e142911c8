"""``layertm serve``: run the HTTP conversion service on uvicorn.

uvicorn runs in factory mode (``service.app:create_app``): each worker process builds its own
application, reads its settings from the environment (``LAYERTM_API_KEY``,
``LAYERTM_CPU_THREADS``, ...) and imports USD and MaterialX once at start-up. ``--workers N``
starts N processes, each with its own ``SO_REUSEPORT`` listening socket so that the kernel
spreads the connections over them (a supervising parent plus N spawned workers, also for N = 1;
:mod:`service.http_server`). Each worker gets one BLAS thread.

SIGTERM or Ctrl-C closes every listening socket at once (new connections are refused), lets the
requests in flight finish (up to ``--graceful-timeout`` seconds) and exits 0. A connection that
has not sent a complete request within ``--read-timeout`` seconds is closed.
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


def _int_in(text: str, low: int, high: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"must be in [{low}, {high}], got {value}")
    return value


def _port(text: str) -> int:
    return _int_in(text, 0, 65535)


def _workers(text: str) -> int:
    return _int_in(text, 1, 64)


def _seconds(text: str) -> int:
    return _int_in(text, 0, 86_400)


def _connections(text: str) -> int:
    return _int_in(text, 1, 1_000_000)


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not 0 < value <= 86_400:  # also refuses NaN
        raise argparse.ArgumentTypeError(f"must be in (0, 86400] seconds, got {text}")
    return value


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the HTTP conversion service (uvicorn)",
        description=(
            "Serve the HTTP API (POST /v1/convert, /v1/lobes, /v1/albedo, /v1/brdf, "
            "/v1/preview; GET "
            "/v1/presets, /healthz, /metrics; docs at /docs). Binds to loopback unless --host "
            "says otherwise. Set LAYERTM_API_KEY to require 'Authorization: Bearer <key>' on "
            "/v1/* and /metrics (/healthz, /docs and /openapi.json need no key)."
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
        type=_seconds,
        default=30,
        metavar="SECONDS",
        help="on SIGTERM, wait at most this long for requests in flight (0 to 86400, "
        "default 30)",
    )
    p.add_argument(
        "--read-timeout",
        type=_timeout,
        default=5.0,
        metavar="SECONDS",
        help="close a connection that has not sent a complete request (headers and body) this "
        "long after it opened or after the previous answer (default 5)",
    )
    p.add_argument(
        "--max-connections",
        type=_connections,
        default=1024,
        metavar="N",
        help="open connections per worker; past it the one waiting longest for its request is "
        "closed (default 1024)",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Start the workers and block until they stop; 0 after SIGTERM / Ctrl-C, 1 if the port
    cannot be bound, 3 if a worker failed to start."""
    from service.http_server import ServeOptions, supervise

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
    opts = ServeOptions(
        host=host,
        port=port,
        log_level=args.log_level,
        access_log=args.access_log,
        graceful_timeout=args.graceful_timeout,
        read_timeout=args.read_timeout,
        max_connections=args.max_connections,
    )
    code = supervise(opts, args.workers)
    if code == 3:
        print("layertm serve: a worker failed to start (see the log above)", file=sys.stderr)
    return code


def _env_key() -> bool:
    return bool(os.environ.get("LAYERTM_API_KEY"))
