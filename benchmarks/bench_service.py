"""Benchmark of the HTTP service: throughput and latency of ``layertm serve`` on loopback.

Starts real servers itself (1 and 2 worker processes, on free loopback ports), drives them with
N concurrent httpx clients (one thread and one keep-alive connection each) for a fixed number of
requests on ``POST /v1/convert`` and ``GET /healthz``, and compares with the in-process time of
the same conversion (``parse_stack`` of the same JSON + ``usd_export.convert``).

Targets (the service's performance goals): zero errors; one client's convert p50 over HTTP
<= 1.3x in-process; 2 workers >= 1.6x the convert throughput of 1 worker at 8 clients;
p99 <= 5x p50.

Admission control is opened wide on these servers (``LAYERTM_QUEUE_MAX=64``,
``LAYERTM_QUEUE_SECONDS=60``): 8 clients on one worker are more than its 2 slots and default
queue of 4 take, so with the defaults most of their requests would be 503s answered in a
millisecond, and the figures would measure refusals, not service. ``load_fault.py`` measures
admission control.

Run: ``.venv/bin/python benchmarks/bench_service.py [--quick]`` (several minutes; ``--quick``
runs a quarter of the requests). The client runs on the same machine and takes CPU from the
servers; the load average before and after is printed so the figures can be judged.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

# the in-process baseline runs like a server worker: one BLAS thread (see layertm serve)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# after the BLAS variables: NumPy (imported by usd_export) reads them when it is imported
from usd_export import DEFAULT_MAX_LOBES  # noqa: E402

STACK = {
    "name": "dusty_gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.1},
        {"type": "medium", "thickness": 1.0, "sigma_s": 0.755, "sigma_a": [0.0, 0.1, 0.3],
         "g": 0.9},
        {"type": "conductor", "ior": [0.18, 0.54, 1.36], "k": [3.42, 2.23, 1.86], "alpha": 0.05},
    ],
}
CONVERT = {"stack": STACK, "format": "usda", "max_lobes": DEFAULT_MAX_LOBES}
#: Admission control out of the way (see the module docstring).
WIDE_OPEN = {"LAYERTM_QUEUE_MAX": "64", "LAYERTM_QUEUE_SECONDS": "60"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def layertm() -> list[str]:
    script = Path(sys.executable).with_name("layertm")
    return [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]


class Server:
    def __init__(self, workers: int, env: dict[str, str] | None = None) -> None:
        self.workers = workers
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = [*layertm(), "serve", "--port", str(self.port), "--workers", str(workers),
               "--log-level", "warning", "--no-access-log"]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            env={**os.environ, **WIDE_OPEN, **(env or {})},
        )  # fmt: skip

    def __enter__(self) -> Server:
        deadline = time.monotonic() + 180  # three servers start at once (USD, MaterialX)
        pids: set[int] = set()
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(self.proc.communicate()[1].decode())
            try:
                with httpx.Client() as c:  # a new connection each time: may land on any worker
                    body = c.get(self.url + "/healthz", timeout=1).json()
                if body["ready"]:
                    pids.add(body["pid"])
                    if len(pids) >= self.workers:
                        return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise RuntimeError("server did not start")

    def __exit__(self, *exc: object) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@dataclass
class Result:
    label: str
    clients: int
    requests: int
    seconds: float
    latencies: list[float]
    errors: int

    @property
    def throughput(self) -> float:
        return self.requests / self.seconds

    def pct(self, q: float) -> float:
        xs = sorted(self.latencies)
        return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]

    def row(self) -> str:
        return (f"{self.label:<34} {self.clients:>3} {self.requests:>6} {self.throughput:>9.1f} "
                f"{1e3 * self.pct(0.5):>8.2f} {1e3 * self.pct(0.99):>8.2f} "
                f"{self.pct(0.99) / self.pct(0.5):>6.2f} {self.errors:>6}")  # fmt: skip


def drive(url: str, method: str, path: str, body: bytes | None, clients: int, total: int,
          label: str, warmup: int = 10) -> Result:  # fmt: skip
    """``total`` requests from ``clients`` threads, each with its own keep-alive connection."""
    lock = threading.Lock()
    remaining = [total]
    latencies: list[float] = []
    errors = [0]
    headers = {"content-type": "application/json"} if body is not None else {}
    start = threading.Barrier(clients + 1)

    def client() -> None:
        with httpx.Client(base_url=url, timeout=30) as c:
            for _ in range(warmup):  # open the connection and warm the worker it landed on
                c.request(method, path, content=body, headers=headers)
            start.wait()
            while True:
                with lock:
                    if remaining[0] == 0:
                        return
                    remaining[0] -= 1
                t0 = time.perf_counter()
                try:
                    r = c.request(method, path, content=body, headers=headers)
                    ok = r.status_code == 200 and len(r.content) > 0
                except httpx.HTTPError:
                    ok = False
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    errors[0] += not ok

    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    return Result(label, clients, total, time.perf_counter() - t0, latencies, errors[0])


def in_process(n: int) -> tuple[float, float]:
    """Median seconds of (convert of a parsed stack, parse_stack of the JSON + convert)."""
    import usd_export
    from service.schema import parse_stack

    text = json.dumps(STACK)
    usd_export.warm_up()
    stack = parse_stack(text)
    for _ in range(10):
        usd_export.convert([stack], "usda", max_lobes=DEFAULT_MAX_LOBES)
    conv, full = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        usd_export.convert([stack], "usda", max_lobes=DEFAULT_MAX_LOBES)
        t1 = time.perf_counter()
        usd_export.convert([parse_stack(text)], "usda", max_lobes=DEFAULT_MAX_LOBES)
        t2 = time.perf_counter()
        conv.append(t1 - t0)
        full.append(t2 - t1)
    return statistics.median(conv), statistics.median(full)


def _convert_loop(n: int) -> float:
    import usd_export
    from service.schema import parse_stack

    stack = parse_stack(json.dumps(STACK))
    usd_export.convert([stack], "usda", max_lobes=DEFAULT_MAX_LOBES)
    t0 = time.perf_counter()
    for _ in range(n):
        usd_export.convert([stack], "usda", max_lobes=DEFAULT_MAX_LOBES)
    return time.perf_counter() - t0


def machine_scaling(n: int) -> float:
    """Throughput of 2 processes converting in parallel / 1 process, without HTTP: what the
    machine offers right now (1.0 if other work takes the second core, ~2 on an idle box)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_convert_loop, [1, 1])  # imports and warm-up in both
        t0 = time.perf_counter()
        pool.map(_convert_loop, [n])
        one = n / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        pool.map(_convert_loop, [n, n])
        two = 2 * n / (time.perf_counter() - t0)
    return two / one


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a quarter of the requests")
    ap.add_argument("--clients", type=int, default=8, help="concurrent clients (default 8)")
    args = ap.parse_args(argv)
    k = 4 if args.quick else 1
    n_lat, n_conv, n_health = 200 // k, 480 // k, 2000 // k

    print(f"load average before: {os.getloadavg()}  (cores: {os.cpu_count()})")
    t_conv, t_full = in_process(100 // k)
    print(f"in-process: convert {1e3 * t_conv:.2f} ms, parse_stack + convert {1e3 * t_full:.2f} ms "
          f"(median)\n")  # fmt: skip

    reference = machine_scaling(40 // k)
    print(f"machine reference: 2 processes / 1 process converting in-process: {reference:.2f}x\n")

    body = json.dumps(CONVERT).encode()
    header = (f"{'run':<34} {'cl':>3} {'req':>6} {'req/s':>9} {'p50 ms':>8} {'p99 ms':>8} "
              f"{'p99/50':>6} {'errors':>6}")  # fmt: skip
    print(header)
    print("-" * len(header))
    results: dict[str, Result] = {}
    # All servers run at once and the runs alternate between them in rounds, so that a change
    # in the machine's load (it is shared) hits every configuration alike; the scaling figure
    # is the median of the per-round ratios.
    configs = [("1 worker", 1, {}), ("2 workers", 2, {}),
               ("1 worker, cpu_threads=1", 1, {"LAYERTM_CPU_THREADS": "1"})]  # fmt: skip
    servers = [Server(w, env) for _, w, env in configs]
    rounds = 3
    try:
        for srv in servers:
            srv.__enter__()
        for (name, _, _), srv in zip(configs, servers, strict=True):
            runs = [
                (f"{name}: convert", "POST", "/v1/convert", body, 1, n_lat),
                (f"{name}: healthz", "GET", "/healthz", None, 1, n_health // 2),
                (f"{name}: healthz", "GET", "/healthz", None, args.clients, n_health),
            ]
            if "cpu_threads" in name:
                runs = []
            for label, method, path, payload, clients, total in runs:
                res = drive(srv.url, method, path, payload, clients, total, label)
                results[f"{label}@{clients}"] = res
                print(res.row(), flush=True)
        # one client over HTTP vs the same conversion in this process, alternating in rounds
        import usd_export
        from service.schema import parse_stack

        text = json.dumps(STACK)
        lat_ratios = []
        for r in range(rounds):
            t_in = []
            for _ in range(n_lat // (2 * rounds)):
                t0 = time.perf_counter()
                usd_export.convert([parse_stack(text)], "usda", max_lobes=DEFAULT_MAX_LOBES)
                t_in.append(time.perf_counter() - t0)
            res = drive(servers[0].url, "POST", "/v1/convert", body, 1, n_lat // rounds,
                        f"1 worker: convert, 1 client r{r + 1}")  # fmt: skip
            print(res.row() + f"   in-process {1e3 * statistics.median(t_in):.1f} ms", flush=True)
            lat_ratios.append(res.pct(0.5) / statistics.median(t_in))
        ratios = []
        for r in range(rounds):
            per: dict[str, Result] = {}
            for (name, _, _), srv in zip(configs, servers, strict=True):
                label = f"{name}: convert r{r + 1}"
                res = drive(srv.url, "POST", "/v1/convert", body, args.clients,
                            n_conv // rounds, label)
                per[name] = res
                results[f"{label}@{args.clients}"] = res
                print(res.row(), flush=True)
            ratios.append(per["2 workers"].throughput / per["1 worker"].throughput)
    finally:
        for srv in servers:
            srv.__exit__()

    one = results["1 worker: convert@1"]
    ratio_http = statistics.median(lat_ratios)
    scale = statistics.median(ratios)
    worst_tail = max(r.pct(0.99) / r.pct(0.5) for r in results.values())
    errors = sum(r.errors for r in results.values())
    print()
    print(f"errors: {errors}  (target 0)")
    print(f"1-client convert p50 over HTTP / in-process (parse + convert): {ratio_http:.2f}x  "
          f"(target <= 1.3; median of rounds {', '.join(f'{x:.2f}' for x in lat_ratios)}); "
          f"first run vs the first in-process median: {one.pct(0.5) / t_full:.2f}x")
    print(f"convert throughput, 2 workers / 1 worker at {args.clients} clients: {scale:.2f}x  "
          f"(target >= 1.6; median of rounds {', '.join(f'{x:.2f}' for x in ratios)})")
    print(f"  (the machine itself offered {reference:.2f}x to two in-process converters)")
    print(f"worst p99/p50 over all runs: {worst_tail:.2f}  (target <= 5)")
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
