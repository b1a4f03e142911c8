"""A real ``layertm serve`` process on a free loopback port: convert over HTTP, open the USD,
then SIGTERM with a request in flight (it must finish) and a clean exit 0."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

STACK = {
    "name": "served gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.2},
        {"type": "conductor", "material": "gold", "alpha": 0.1},
    ],
}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def layertm_command() -> list[str]:
    script = Path(sys.executable).with_name("layertm")
    if script.exists():
        return [str(script)]
    found = shutil.which("layertm")
    return [found] if found else [sys.executable, "-m", "service.cli"]


class Server:
    """``layertm serve`` in a subprocess; waits until /healthz says ready."""

    def __init__(self, *args: str, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [*layertm_command(), "serve", "--port", str(self.port), "--log-level", "warning",
             *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, **(env or {})},
        )

    def wait_ready(self, timeout: float = 90.0) -> dict:  # USD start-up on a busy machine
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited early: {self.proc.communicate()}")
            try:
                r = httpx.get(self.url + "/healthz", timeout=1.0)
                if r.status_code == 200 and r.json()["ready"]:
                    return r.json()
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise AssertionError("server did not become ready")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=10)


@pytest.fixture
def server():
    servers: list[Server] = []

    def start(*args: str, **kw) -> Server:
        s = Server(*args, **kw)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop()


def test_serve_converts_and_shuts_down_gracefully(server, tmp_path: Path) -> None:
    from pxr import Usd, UsdShade

    key = "test-key-123"
    t0 = time.monotonic()
    srv = server(env={"LAYERTM_API_KEY": key})  # the workers read the key from the environment
    health = srv.wait_ready()  # /healthz needs no key
    startup = time.monotonic() - t0
    assert health["status"] == "ok" and startup < 15
    auth = {"Authorization": f"Bearer {key}"}
    assert httpx.get(srv.url + "/v1/presets").status_code == 401

    # convert over HTTP and open the file with usd-core
    r = httpx.post(
        srv.url + "/v1/convert", json={"stack": STACK, "format": "usda"}, headers=auth, timeout=10
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "model/vnd.usda"
    name = r.headers["content-disposition"].split('filename="')[1].rstrip('"')
    path = tmp_path / name
    path.write_bytes(r.content)
    stage = Usd.Stage.Open(str(path))
    assert any(p.IsA(UsdShade.Material) for p in stage.Traverse())

    # a request in flight: the headers and half of the body are sent, then SIGTERM arrives
    body = json.dumps({"stack": STACK, "format": "usdc", "max_lobes": 4}).encode()
    head = (
        f"POST /v1/convert HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        f"Authorization: Bearer {key}\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    ).encode()
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as sock:
        sock.sendall(head + body[:20])
        time.sleep(0.3)
        srv.proc.send_signal(signal.SIGTERM)
        time.sleep(0.5)
        assert srv.proc.poll() is None, "the server quit with a request in flight"
        sock.sendall(body[20:])
        raw = b""
        while chunk := sock.recv(65536):
            raw += chunk
    status_line, _, rest = raw.partition(b"\r\n")
    assert status_line.startswith(b"HTTP/1.1 200"), raw[:300]
    payload = rest.partition(b"\r\n\r\n")[2]
    assert payload.startswith(b"PXR-USDC")

    # after the shutdown began, no new connection is accepted, and the process exits 0
    assert srv.proc.wait(timeout=10) == 0
    with pytest.raises(httpx.TransportError):
        httpx.get(srv.url + "/healthz", timeout=1.0)
    err = srv.proc.communicate(timeout=5)[1].decode()
    assert f"http://127.0.0.1:{srv.port}/docs" in err


@pytest.mark.slow
def test_serve_two_workers_share_the_connections_and_stop_on_sigterm(server) -> None:
    srv = server("--workers", "2")
    srv.wait_ready(timeout=60)
    pids: list[int] = []
    deadline = time.monotonic() + 30
    # each new connection lands on a worker chosen by the kernel (SO_REUSEPORT hash); both
    # must come up, and none may take most of the connections (one socket shared by both
    # gave one worker 74-100 % of them)
    while len(pids) < 80 and time.monotonic() < deadline:
        with httpx.Client() as c:
            body = c.get(srv.url + "/healthz").json()
        if body["ready"]:
            pids.append(body["pid"])
    assert len(set(pids)) == 2
    assert max(pids.count(p) for p in set(pids)) / len(pids) <= 0.7  # binomial p=0.5: 3.6 sd
    srv.proc.send_signal(signal.SIGTERM)
    assert srv.proc.wait(timeout=30) == 0


def test_serve_closes_a_connection_that_sends_its_headers_too_slowly(server) -> None:
    srv = server("--read-timeout", "1")
    srv.wait_ready(timeout=60)
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as sock:
        t0 = time.monotonic()
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # never the blank line
        closed = b""
        while time.monotonic() - t0 < 5:
            try:
                sock.sendall(b"X")  # a byte at a time keeps uvicorn's own timer off
                sock.settimeout(0.3)
                closed = sock.recv(100)
                if closed == b"":
                    break
            except TimeoutError:
                continue
            except OSError:  # reset: closed as well
                break
        elapsed = time.monotonic() - t0
    assert 0.9 <= elapsed < 3, elapsed
    # and a client that sends its request in time is served, on the same server
    assert httpx.get(srv.url + "/healthz", timeout=5).status_code == 200
    # also when the answer takes longer than the read timeout (a cold stack with 63 distinct
    # indices: ~2 s of CPU; 40 took 0.7 s once tmx's set-up got faster), with
    # "Connection: close" (h11 state MUST_CLOSE, not DONE)
    layers = [{"type": "dielectric", "ior": 1.2 + 0.013 * i, "alpha": 0.2} for i in range(63)]
    deep = {"name": "deep", "layers": [*layers, STACK["layers"][-1]]}
    t0 = time.monotonic()
    r = httpx.post(srv.url + "/v1/lobes", json={"stack": deep, "theta_deg": [0, 30]},
                   headers={"Connection": "close"}, timeout=30)  # fmt: skip
    took = time.monotonic() - t0
    assert r.status_code == 200, (r.status_code, took)
    assert took > 1.0  # otherwise this part proves nothing on this machine


def test_serve_rejects_bad_flags() -> None:
    out = subprocess.run(
        [*layertm_command(), "serve", "--workers", "0"], capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 2
    assert "--workers" in out.stderr


def test_serve_reports_a_port_in_use() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run(
            [*layertm_command(), "serve", "--port", str(port)], capture_output=True, text=True,
            timeout=30,
        )  # fmt: skip
    assert out.returncode == 1
    assert "Address already in use" in out.stderr


def test_an_internal_error_keeps_the_keep_alive_connection_usable() -> None:
    """A route that fails unexpectedly answers a logged 500, and the same connection serves the
    next request (Starlette's last-resort handler re-raised, and uvicorn closed the connection)."""
    import threading

    import uvicorn
    from fastapi import APIRouter

    from service.app import create_app
    from service.settings import Settings

    app = create_app(Settings(warm_up=False))
    extra = APIRouter()

    @extra.get("/test/route-bug")
    async def route_bug() -> None:
        raise RuntimeError("forced")

    app.include_router(extra)
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="critical", lifespan="off")
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not srv.started and time.monotonic() < deadline:
            time.sleep(0.02)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as c:
            r = c.get("/test/route-bug")
            assert r.status_code == 500 and r.json()["detail"][0]["loc"] == "server"
            first = r.extensions["network_stream"].get_extra_info("socket").getsockname()
            r = c.get("/healthz")
            assert r.status_code == 200
            again = r.extensions["network_stream"].get_extra_info("socket").getsockname()
        assert first == again  # the same TCP connection
    finally:
        srv.should_exit = True
        thread.join(timeout=10)


@pytest.mark.slow
def test_load_fault_script_quick_cpu_sigterm_and_slow_clients() -> None:
    """benchmarks/load_fault.py in its quick mode: under 8 concurrent worst-case requests every
    small request is answered (200 or 503; the within-1-s figure is the script's to measure: a
    machine busy with other work stretches it) and a small request right after is answered 200;
    slow clients are closed, the log bounded; SIGTERM refuses new connections at once,
    finishes the request in flight and exits 0."""
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "load_fault.py"
    out = subprocess.run(
        [sys.executable, str(script), "--quick", "--only", "cpu,slow,sigterm"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    results = json.loads(out.stdout.strip().splitlines()[-1])
    for name in ("cpu.small_answered_frac", "cpu.small_after_load_status",
                 "slow.closed_by_server_frac", "slow.log_growth_bytes",
                 "sigterm.new_connection_refused", "sigterm.in_flight_status",
                 "sigterm.exit_code"):  # fmt: skip
        assert results[name]["pass"], (name, results[name], out.stdout)
