"""Request metrics in the Prometheus text exposition format (version 0.0.4), without a dependency.

One :class:`Metrics` lives in each worker process (the service is stateless, so a scrape sees the
worker it lands on; the ``pid`` label of ``layertm_worker_info`` tells them apart). The ASGI
:class:`MetricsMiddleware` sits outermost, so it counts every answer, including 401, 413 and the
errors produced by the other middlewares. Routes are labelled by their path template
(``/v1/convert``), never by the raw path, so that a scan of random URLs cannot grow the label set:
unknown paths share the label ``unmatched``.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import defaultdict
from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["CONTENT_TYPE", "DEFAULT_BUCKETS", "Metrics", "MetricsMiddleware"]

#: The media type of the text exposition format.
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

#: Latency histogram buckets, seconds: a healthz answers in well under 1 ms, a conversion in
#: 5-20 ms, a Monte Carlo request in up to a few seconds.
DEFAULT_BUCKETS: tuple[float, ...] = (
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
)  # fmt: skip

UNMATCHED = "unmatched"


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _labels(pairs: Iterable[tuple[str, str]]) -> str:
    body = ",".join(f'{k}="{_escape(v)}"' for k, v in pairs)
    return "{" + body + "}" if body else ""


def _number(x: float) -> str:
    if math.isinf(x):
        return "+Inf" if x > 0 else "-Inf"
    return repr(float(x)) if not float(x).is_integer() else str(int(x))


class Metrics:
    """Thread-safe counters and a latency histogram for the HTTP requests of one process."""

    def __init__(self, buckets: Iterable[float] = DEFAULT_BUCKETS) -> None:
        self.buckets = tuple(sorted(float(b) for b in buckets))
        self._lock = threading.Lock()
        self._requests: dict[tuple[str, str, str], int] = defaultdict(int)
        self._errors: dict[tuple[str, str], int] = defaultdict(int)
        self._hist_counts: dict[tuple[str, str], list[int]] = {}
        self._hist_sum: dict[tuple[str, str], float] = defaultdict(float)
        self._in_flight = 0
        self.start_time = time.time()

    def started(self) -> None:
        """Count one request in flight."""
        with self._lock:
            self._in_flight += 1

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        """Record one finished request (and take it out of the in-flight gauge)."""
        key = (method, route)
        with self._lock:
            self._in_flight -= 1
            self._requests[(method, route, str(status))] += 1
            if status >= 400:
                self._errors[(route, "server" if status >= 500 else "client")] += 1
            counts = self._hist_counts.get(key)
            if counts is None:
                counts = self._hist_counts[key] = [0] * (len(self.buckets) + 1)
            # bucket i counts observations <= buckets[i]; the last slot is +Inf
            i = next((j for j, b in enumerate(self.buckets) if seconds <= b), len(self.buckets))
            counts[i] += 1
            self._hist_sum[key] += seconds

    def render(self) -> str:
        """The metrics as Prometheus text exposition (version 0.0.4)."""
        with self._lock:
            requests = dict(self._requests)
            errors = dict(self._errors)
            hist = {k: list(v) for k, v in self._hist_counts.items()}
            sums = dict(self._hist_sum)
            in_flight = self._in_flight
        out: list[str] = []

        out += [
            "# HELP layertm_http_requests_total HTTP requests answered, by method, route and "
            "status.",
            "# TYPE layertm_http_requests_total counter",
        ]
        for (method, route, status), n in sorted(requests.items()):
            lab = _labels([("method", method), ("route", route), ("status", status)])
            out.append(f"layertm_http_requests_total{lab} {n}")

        out += [
            "# HELP layertm_http_errors_total HTTP error answers by route and kind "
            "(client: 4xx, server: 5xx).",
            "# TYPE layertm_http_errors_total counter",
        ]
        for (route, kind), n in sorted(errors.items()):
            lab = _labels([("route", route), ("kind", kind)])
            out.append(f"layertm_http_errors_total{lab} {n}")

        out += [
            "# HELP layertm_http_request_duration_seconds Time from the request to the end of "
            "the response body.",
            "# TYPE layertm_http_request_duration_seconds histogram",
        ]
        for (method, route), counts in sorted(hist.items()):
            base = [("method", method), ("route", route)]
            cumulative = 0
            for le, c in zip((*self.buckets, math.inf), counts, strict=True):
                cumulative += c
                lab = _labels([*base, ("le", _number(le))])
                out.append(f"layertm_http_request_duration_seconds_bucket{lab} {cumulative}")
            lab = _labels(base)
            out.append(f"layertm_http_request_duration_seconds_sum{lab} {sums[(method, route)]!r}")
            out.append(f"layertm_http_request_duration_seconds_count{lab} {cumulative}")

        out += [
            "# HELP layertm_http_requests_in_flight HTTP requests being answered now.",
            "# TYPE layertm_http_requests_in_flight gauge",
            f"layertm_http_requests_in_flight {in_flight}",
            "# HELP layertm_process_start_time_seconds Start time of this worker, Unix seconds.",
            "# TYPE layertm_process_start_time_seconds gauge",
            f"layertm_process_start_time_seconds {self.start_time!r}",
            "# HELP layertm_worker_info The worker process that answered this scrape.",
            "# TYPE layertm_worker_info gauge",
            f"layertm_worker_info{_labels([('pid', str(os.getpid()))])} 1",
        ]
        return "\n".join(out) + "\n"


class MetricsMiddleware:
    """ASGI middleware: time every HTTP request and record it in ``metrics``.

    The duration runs until the last body chunk is sent. The route label is the matched route's
    path template (set by the router in ``scope["route"]``), the path if it is one of
    ``known_paths`` (for answers given before routing), or ``unmatched``.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics, known_paths: Iterable[str] = ()) -> None:
        self.app = app
        self.metrics = metrics
        # requests rejected before routing (401, 413) are labelled by their path if it is one
        # of ours; the routes have no path parameters, so the path is the template
        self.known_paths = frozenset(known_paths)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500  # if the app fails before it starts a response, the server answers 500

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        self.metrics.started()
        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            label = getattr(route, "path", None)
            if label is None:
                label = scope["path"] if scope["path"] in self.known_paths else UNMATCHED
            self.metrics.observe(scope["method"], label, status, time.perf_counter() - t0)
