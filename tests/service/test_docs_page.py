"""``/docs`` renders with no internet: a real uvicorn server and a headless Chromium.

The browser runs with its background networking off and a proxy that goes nowhere for every
host but the loopback server, so an asset loaded from a CDN would fail and the rendered page
would lack the operations. Skipped (with the reason) where Chromium is missing or cannot start:
install it with ``apt-get install -y chromium``.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.routes.docs import ASSETS

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = _free_port()
    env = {"PATH": "/usr/bin:/bin", "LAYERTM_CPU_THREADS": "1"}
    log = tmp_path_factory.mktemp("docs_server") / "server.log"
    with log.open("wb") as sink:
        proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app",
             "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=sink, stderr=subprocess.STDOUT,
        )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            try:
                with urllib.request.urlopen(url + "/healthz", timeout=1) as r:
                    if r.status == 200:
                        break
            except OSError:
                if proc.poll() is not None:
                    break
                time.sleep(0.1)
        else:
            pytest.fail("the server did not answer within 60 s: " + log.read_text()[-2000:])
        if proc.poll() is not None:
            pytest.fail("the server exited: " + log.read_text()[-2000:])
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_docs_and_its_assets_are_served_locally(server: str) -> None:
    with urllib.request.urlopen(server + "/docs", timeout=5) as r:
        page = r.read().decode()
    assert "cdn." not in page and "https://" not in page
    for name, media_type in ASSETS.items():
        assert f"/docs/assets/{name}" in page
        with urllib.request.urlopen(f"{server}/docs/assets/{name}", timeout=5) as r:
            assert r.headers["content-type"].startswith(media_type)
            assert len(r.read()) > 1000


def test_docs_render_the_operations_in_a_headless_browser(server: str, tmp_path: Path) -> None:
    browser = _browser()
    if browser is None:
        pytest.skip("no chromium on PATH (apt-get install -y chromium)")
    cmd = [
        browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--no-default-browser-check", f"--user-data-dir={tmp_path}",
        # every host but the loopback server goes to a proxy that does not exist: no internet
        "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=127.0.0.1",
        "--virtual-time-budget=15000", "--dump-dom", server + "/docs",
    ]  # fmt: skip
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"chromium could not run here: {e}")
    dom = done.stdout
    if done.returncode != 0 and "<html" not in dom:
        pytest.skip(f"chromium could not start: {done.stderr.strip()[-300:]}")
    # Swagger UI ran (it builds these nodes from /openapi.json) and lists every operation
    assert 'class="swagger-ui' in dom, dom[-2000:]
    assert "Failed to load API definition" not in dom
    for path in ("/v1/convert", "/v1/lobes", "/v1/albedo", "/v1/brdf", "/v1/preview",
                 "/v1/presets", "/healthz"):  # fmt: skip
        assert path in dom, path
    assert "Export a stack to USD or MaterialX" in dom  # an operation's summary
