"""Load and fault script of ``layertm serve --workers 2`` (the service's robustness targets).

Starts its own server on a free 127.0.0.1 port, runs five bounded scenarios and stops it:

1. ``cpu``: 8 concurrent worst-case valid requests (``/v1/lobes``, 64 layers with 63 distinct
   indices, 256 angles, each stack new, so each pays the cold set-up; half of the clients hang
   up after 0.3 s) while ``/healthz`` is probed every 50 ms and small ``/v1/lobes`` requests
   run back to back. Targets: ``/healthz`` p99 <= 0.2 s; every small request answered (200 or
   503) within 1 s; abandoned work killed (CPU slots free again within ~1 s).
2. ``spread``: 8 clients, each request on a new connection: no worker above 60 % of them.
3. ``slow``: N connections (2,000; quick: 300) sending headers a byte a second. Targets:
   ``/healthz`` answers within 1 s throughout; the slow connections are closed by the server
   after its read timeout (5 s); the server log stays small (< 100 kB).
4. ``memory``: a stream of new 64-layer stacks (24 distinct indices, so that each finishes
   within the deadline on a busy machine; ``/v1/lobes`` at 8 angles, two clients): the
   largest resident memory of a worker plus its forkserver and CPU slots (shared pages counted
   in each) stays under the documented budget (worker + slots x ``slot_memory_bytes``).
5. ``sigterm``: a request in flight and slow clients connected, then SIGTERM: a new connection
   is refused at once, the request in flight is answered 200, the exit code is 0, and the
   shutdown takes far less than the graceful timeout (30 s).

Run: ``.venv/bin/python benchmarks/load_fault.py [--quick] [--only cpu,spread,...]``. Every
scenario is bounded in requests and seconds (the full run takes a few minutes, ``--quick`` about
one); the script prints one line per figure, its target and PASS/MISS, and a JSON
summary last. The clients share the machine with the server (2 cores here), which slows both.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx

HOST = "127.0.0.1"  # loopback only, by design
GOLD = {"type": "conductor", "material": "gold", "alpha": 0.1}
SMALL = {"stack": {"name": "g", "layers": [{"type": "dielectric", "ior": 1.5, "alpha": 0.2}, GOLD]},
         "theta_deg": [0, 30]}  # fmt: skip
_counter = iter(range(10**9))


def worst_case(k: int | None = None, distinct: int = 63) -> dict[str, Any]:
    """A 64-layer stack with ``distinct`` distinct indices, new for every call (a cold set-up)."""
    k = next(_counter) if k is None else k
    base = 1.2 + (k % 997) * 1e-4
    layers = [{"type": "dielectric", "ior": round(base + 0.013 * (i % distinct), 6),
               "alpha": 0.2} for i in range(63)]  # fmt: skip
    return {"stack": {"name": f"deep{k}", "layers": [*layers, GOLD]},
            "theta_deg": [0.35 * i for i in range(256)]}  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def layertm() -> list[str]:
    script = Path(sys.executable).with_name("layertm")
    return [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]


def raw_post(port: int, path: str, body: dict[str, Any], timeout: float) -> int:
    """POST on a new raw connection (``Connection: close``); the status, or 0 if the client gave
    up after ``timeout`` s (it hangs up). Raw sockets keep the client's own cost small."""
    data = json.dumps(body).encode()
    head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n").encode()  # fmt: skip
    with socket.create_connection((HOST, port), timeout=timeout) as s:
        s.sendall(head + data)
        first = b""
        try:
            while len(first) < 12:
                chunk = s.recv(65536)
                if not chunk:
                    break
                first += chunk
            while s.recv(1 << 20):  # the rest of the answer
                pass
        except TimeoutError:
            return 0
    return int(first[9:12]) if first.startswith(b"HTTP/1.1 ") else -1


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


class Server:
    def __init__(self, workers: int = 2) -> None:
        self.port = free_port()
        self.url = f"http://{HOST}:{self.port}"
        self.log_path = Path(f"/tmp/layertm-load-{os.getpid()}-{self.port}.log")
        self.log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [*layertm(), "serve", "--host", HOST, "--port", str(self.port), "--workers",
             str(workers), "--no-access-log", "--log-level", "info"],
            stdout=self.log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 90
        pids: set[int] = set()
        while time.monotonic() < deadline and len(pids) < workers:
            try:
                with httpx.Client(timeout=2) as c:
                    body = c.get(self.url + "/healthz").json()
                if body.get("ready"):
                    pids.add(body["pid"])
            except httpx.TransportError:
                time.sleep(0.2)
        if len(pids) < workers:
            self.stop()
            raise SystemExit("the server did not become ready in 90 s")
        self.workers = sorted(pids)

    def log_bytes(self) -> int:
        self.log.flush()
        return self.log_path.stat().st_size

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=40)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()
        notable = [line for line in self.log_path.read_text(errors="replace").splitlines()
                   if any(w in line for w in ("ERROR", "Traceback", "restarting", "WARNING"))]
        print(f"server log: {self.log_path.stat().st_size} bytes, {len(notable)} notable lines")
        for line in notable[:10]:
            print("  | " + line[:160])
        self.log_path.unlink(missing_ok=True)


def tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            pages = int(Path(f"/proc/{p}/statm").read_text().split()[1])
            total += pages * os.sysconf("SC_PAGE_SIZE")
        except OSError:
            pass
        todo += children.get(p, [])
    return total


class Prober(threading.Thread):
    """``/healthz`` every ``every`` s on a new connection; latencies (a failure counts 10 s)."""

    def __init__(self, url: str, every: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.url, self.every = url, every
        self.times: list[float] = []
        self.failures = 0
        self.stop = threading.Event()

    def run(self) -> None:
        port = int(self.url.rsplit(":", 1)[1])
        request = b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
        while not self.stop.is_set():
            t = time.perf_counter()
            try:  # a raw socket: the client's own overhead (and GIL) stays out of the figure
                with socket.create_connection((HOST, port), timeout=5) as s:
                    s.sendall(request)
                    data = b""
                    while chunk := s.recv(4096):
                        data += chunk
                if not data.startswith(b"HTTP/1.1 200"):
                    raise OSError(data[:40])
                self.times.append(time.perf_counter() - t)
            except OSError:
                self.failures += 1
                self.times.append(10.0)
            self.stop.wait(self.every)


def report(results: dict[str, Any], name: str, value: float, target: str, ok: bool) -> None:
    results[name] = {"value": round(value, 4), "target": target, "pass": bool(ok)}
    print(f"  {name:<42} {value:10.3f}   target {target:<14} {'PASS' if ok else 'MISS'}",
          flush=True)  # fmt: skip


def scenario_cpu(srv: Server, quick: bool, results: dict[str, Any]) -> None:
    print("cpu: 8 concurrent worst-case /v1/lobes (4 hang up after 0.3 s), probes, small requests")
    seconds = 6.0 if quick else 15.0
    prober = Prober(srv.url)
    prober.start()
    heavy_status: list[str] = []
    small: list[tuple[float, int]] = []
    stop = threading.Event()

    def heavy(k: int) -> None:
        hang_up = k % 2 == 0
        while not stop.is_set():
            try:
                code = raw_post(srv.port, "/v1/lobes", worst_case(), 0.3 if hang_up else 30)
                heavy_status.append("hung up" if code == 0 else str(code))
            except OSError as e:
                heavy_status.append(type(e).__name__)

    def normal() -> None:
        while not stop.is_set():
            t = time.perf_counter()
            try:
                code = raw_post(srv.port, "/v1/lobes", SMALL, 10)
            except OSError:
                code = -1
            small.append((time.perf_counter() - t, code))
            time.sleep(0.05)

    threads = [threading.Thread(target=heavy, args=(k,), daemon=True) for k in range(8)]
    threads.append(threading.Thread(target=normal, daemon=True))
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join(timeout=35)
    # abandoned work must be gone: a small request right after gets a slot at once
    time.sleep(1.0)
    t = time.perf_counter()
    after = httpx.post(srv.url + "/v1/lobes", json=SMALL, timeout=10).status_code
    after_s = time.perf_counter() - t
    prober.stop.set()
    prober.join()
    lat = [s for s, _ in small]
    answered = [s for s, code in small if code in (200, 503)]
    within = sum(1 for s, code in small if code in (200, 503) and s <= 1.0)
    codes = {str(c): sum(1 for _, k in small if k == c) for c in {k for _, k in small}}
    heavy_counts = {c: heavy_status.count(c) for c in set(heavy_status)}
    print(f"  heavy answers {heavy_counts}; small answers {codes}")
    p99 = pct(prober.times, 0.99)
    print(f"  {len(prober.times)} health probes, {len(small)} small requests")
    report(results, "cpu.healthz_p99_s", p99, "<= 0.2", p99 <= 0.2)
    report(results, "cpu.healthz_max_s", max(prober.times), "(info)", True)
    report(results, "cpu.small_answered_within_1s_frac", within / max(1, len(small)), "== 1",
           within == len(small) and len(answered) == len(small))  # fmt: skip
    report(results, "cpu.small_answered_frac", len(answered) / max(1, len(small)), "== 1",
           len(answered) == len(small))  # fmt: skip
    report(results, "cpu.small_p99_s", pct(lat, 0.99), "<= 1.0", pct(lat, 0.99) <= 1.0)
    report(results, "cpu.small_after_load_s", after_s, "< 1.0 and 200",
           after_s < 1.0 and after == 200)  # fmt: skip
    report(results, "cpu.small_after_load_status", after, "== 200", after == 200)


def scenario_spread(srv: Server, quick: bool, results: dict[str, Any]) -> None:
    print("spread: 8 clients, a new connection per /healthz")
    n = 25 if quick else 100
    pids: list[int] = []
    lock = threading.Lock()

    def client() -> None:
        request = b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
        for _ in range(n):
            with socket.create_connection((HOST, srv.port), timeout=10) as s:
                s.sendall(request)
                data = b""
                while chunk := s.recv(4096):
                    data += chunk
            pid = json.loads(data.partition(b"\r\n\r\n")[2])["pid"]
            with lock:
                pids.append(pid)

    threads = [threading.Thread(target=client) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    share = max(pids.count(p) for p in set(pids)) / len(pids)
    report(results, "spread.max_worker_share", share, "<= 0.6", share <= 0.6)


def scenario_slow(srv: Server, quick: bool, results: dict[str, Any]) -> None:
    n = 300 if quick else 2000
    print(f"slow: {n} connections sending headers a byte a second")
    log0 = srv.log_bytes()
    socks: list[socket.socket] = []
    for _ in range(n):
        try:
            s = socket.create_connection((HOST, srv.port), timeout=2)
            s.setblocking(False)
            socks.append(s)
        except OSError:
            break
    prober = Prober(srv.url, every=0.1)
    prober.start()
    header = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 200
    t0 = time.monotonic()
    closed_at: list[float] = []
    alive = list(socks)
    pos = 0
    while time.monotonic() - t0 < (8 if quick else 12) and alive:
        still = []
        for s in alive:
            try:
                s.send(header[pos % len(header) : pos % len(header) + 1])
                still.append(s)
            except (BlockingIOError, InterruptedError):
                still.append(s)
            except OSError:
                closed_at.append(time.monotonic() - t0)
                s.close()
        # a closed peer shows up as a reset on the next send, or as EOF on a read
        for s in list(still):
            try:
                if s.recv(1) == b"":
                    still.remove(s)
                    closed_at.append(time.monotonic() - t0)
                    s.close()
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                still.remove(s)
                closed_at.append(time.monotonic() - t0)
                s.close()
        alive = still
        pos += 1
        time.sleep(1.0)
    for s in alive:
        s.close()
    prober.stop.set()
    prober.join()
    print(f"  opened {len(socks)}; closed by the server: {len(closed_at)}, "
          f"median after {pct(closed_at, 0.5):.1f} s")  # fmt: skip
    report(results, "slow.connections_opened", len(socks), f"== {n}", len(socks) == n)
    report(results, "slow.healthz_max_s", max(prober.times), "<= 1.0", max(prober.times) <= 1.0)
    report(results, "slow.closed_by_server_frac", len(closed_at) / max(1, len(socks)), "== 1",
           len(closed_at) == len(socks))  # fmt: skip
    grown = srv.log_bytes() - log0
    report(results, "slow.log_growth_bytes", grown, "< 100000", grown < 100_000)


def scenario_memory(srv: Server, quick: bool, results: dict[str, Any]) -> None:
    from service.settings import Settings

    n = 4 if quick else 16
    settings = Settings.from_env({})
    worker_own = 400 * 2**20  # a worker with USD, MaterialX and its forkserver (measured ~300 MB)
    budget = worker_own + settings.cpu_threads * settings.slot_memory_bytes
    print(f"memory: {n} new 64-layer stacks, 2 clients; budget per worker {budget >> 20} MB")
    peak = 0
    codes: list[int] = []
    todo = iter(range(n))
    lock = threading.Lock()

    def client() -> None:
        nonlocal peak
        while True:
            with lock:
                if next(todo, None) is None:
                    return
            # a new stack's set-up (and its cache entries) at 8 angles: finishes under load
            body = {**worst_case(distinct=24), "theta_deg": [10.0 * i for i in range(8)]}
            codes.append(raw_post(srv.port, "/v1/lobes", body, 60))
            rss = max(tree_rss(p) for p in srv.workers)
            with lock:
                peak = max(peak, rss)

    threads = [threading.Thread(target=client) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(f"  answers {sorted(codes)}")
    report(results, "memory.worker_tree_peak_mb", peak / 2**20, f"<= {budget >> 20}",
           peak <= budget)  # fmt: skip


def scenario_sigterm(srv: Server, quick: bool, results: dict[str, Any]) -> None:
    print("sigterm: a request in flight and 50 slow clients, then SIGTERM")
    slow = []
    for _ in range(50):
        s = socket.create_connection((HOST, srv.port))
        s.send(b"POST /v1/lobes HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n{")
        slow.append(s)
    # the request in flight: sent in full (a conversion with 32 lobes), its answer not read yet
    data = json.dumps({"stack": SMALL["stack"], "max_lobes": 32}).encode()
    head = (f"POST /v1/convert HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n").encode()  # fmt: skip
    flight = socket.create_connection((HOST, srv.port), timeout=30)
    flight.sendall(head + data)
    time.sleep(0.05)
    t0 = time.monotonic()
    srv.proc.send_signal(signal.SIGTERM)
    time.sleep(0.3)
    refused_in = float("nan")
    t1 = time.monotonic()
    try:
        socket.create_connection((HOST, srv.port), timeout=2).close()
        refused = False
    except OSError:
        refused, refused_in = True, time.monotonic() - t1
    answer = b""
    try:
        while chunk := flight.recv(65536):
            answer += chunk
    except OSError as e:
        answer = repr(e).encode()
    flight.close()
    status = answer[:12].decode(errors="replace")
    code = srv.proc.wait(timeout=40)
    took = time.monotonic() - t0
    for s in slow:
        s.close()
    print(f"  in-flight answer: {status!r}")
    report(results, "sigterm.new_connection_refused", float(refused), "== 1", refused)
    report(results, "sigterm.refusal_s", refused_in, "< 0.1", refused_in < 0.1)
    ok = status == "HTTP/1.1 200"
    report(results, "sigterm.in_flight_status", float(ok), "== 1 (200)", ok)
    report(results, "sigterm.exit_code", code, "== 0", code == 0)
    # the slow clients are cut by the 5 s read timeout, not by the 30 s graceful timeout
    report(results, "sigterm.shutdown_s", took, "< 15", took < 15)


SCENARIOS = {"spread": scenario_spread, "cpu": scenario_cpu, "slow": scenario_slow,
             "memory": scenario_memory, "sigterm": scenario_sigterm}  # fmt: skip


def run(quick: bool, only: list[str]) -> dict[str, Any]:
    results: dict[str, Any] = {}
    srv = Server(workers=2)
    try:
        for name in only:
            if name != "sigterm":
                SCENARIOS[name](srv, quick, results)
        if "sigterm" in only:
            scenario_sigterm(srv, quick, results)
    finally:
        srv.stop()
    return results


def _interrupted(signum: int, _frame: Any) -> None:
    raise SystemExit(f"stopped by signal {signum}")  # so that the server is stopped too


def main() -> int:
    signal.signal(signal.SIGTERM, _interrupted)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer requests and connections")
    ap.add_argument("--only", default=",".join(SCENARIOS), help="comma-separated scenarios")
    args = ap.parse_args()
    only = [s for s in args.only.split(",") if s]
    unknown = set(only) - set(SCENARIOS)
    if unknown:
        ap.error(f"unknown scenarios: {sorted(unknown)}")
    results = run(args.quick, only)
    print(json.dumps(results))
    return 0 if all(r["pass"] for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
