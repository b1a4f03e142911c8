"""The HTTP conversion service: ``create_app(settings)`` builds the FastAPI application.

Run it with ``layertm serve`` (uvicorn, factory mode: each worker process calls
``create_app()``, which reads :class:`service.settings.Settings` from the environment).

Layers of one request, outermost first:

1. :class:`service.metrics.MetricsMiddleware` counts and times every answer.
2. :class:`ApiKeyMiddleware` (only with an API key): 401 without the right bearer token.
3. :class:`BodyLimitMiddleware`: reads the raw body, 413 past the limit, before any parsing.
4. FastAPI: routing, validation (400 malformed JSON, 422 invalid body), the route.
5. :class:`InternalErrorMiddleware`: an unexpected exception is a logged 500, and the
   keep-alive connection stays usable.
6. The route runs the CPU-bound work in one of the worker's CPU slots, a killable child process
   (:mod:`service.worker_pool`), so the event loop keeps answering (health checks, other
   requests) while it runs, a request past its deadline or whose client went away is stopped
   at once, and a full queue is answered 503 with ``Retry-After``.

At start-up (lifespan) each worker starts its CPU slots: children of a forkserver that has
imported the models, USD and MaterialX, loaded the MaterialX libraries and run one small
conversion to every format, so no request pays for them; the worker process itself never imports
USD or MaterialX. ``/healthz`` reports their versions, asked of a slot at start-up.
The service keeps no state between requests beyond its metrics.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio.to_thread
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.http_errors import (
    ProblemError,
    error_response,
    malformed_json_problems,
    problems_from_errors,
)
from service.metrics import Metrics, MetricsMiddleware
from service.routes import ROUTERS
from service.routes.docs import DOCS_PUBLIC_PATHS
from service.settings import Settings
from service.worker_child import library_versions
from service.worker_pool import CpuPool, InternalError

__all__ = ["ApiKeyMiddleware", "BodyLimitMiddleware", "InternalErrorMiddleware", "create_app"]

log = logging.getLogger("layertm.service")

#: Longest start-up of the CPU slots (their forkserver imports USD and MaterialX), seconds.
STARTUP_SECONDS = 120.0
#: Paths that need no API key: the health probe, and the docs page with its assets and the OpenAPI
#: document (the API's description is no secret, and a docs page that cannot read it shows
#: nothing); every /v1 route and /metrics need the key.
PUBLIC_PATHS = frozenset({"/healthz"}) | DOCS_PUBLIC_PATHS


async def _send_error(
    send: Send, status: int, loc: str, msg: str, headers: dict[str, str] | None = None
) -> None:
    response = error_response(status, [{"loc": loc, "msg": msg}], headers)
    await response({"type": "http"}, _no_receive, send)


async def _no_receive() -> Message:  # pragma: no cover - a plain response never reads
    return {"type": "http.disconnect"}


class ApiKeyMiddleware:
    """401 for every HTTP request but ``PUBLIC_PATHS`` without ``Authorization: Bearer <key>``.

    The token is compared in constant time: both sides are hashed first (SHA-256), so
    :func:`hmac.compare_digest` compares equal-length digests and the timing reveals neither
    the key nor its length.
    """

    def __init__(self, app: ASGIApp, api_key: str) -> None:
        self.app = app
        self._expected = hashlib.sha256(api_key.encode()).digest()

    def _authorized(self, scope: Scope) -> bool:
        header = b""
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                header = value
                break
        scheme, _, token = header.partition(b" ")
        got = hashlib.sha256(token.strip()).digest()
        # evaluate both, so that the time does not depend on which part is wrong
        ok_token = hmac.compare_digest(got, self._expected)
        return scheme.lower() == b"bearer" and ok_token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        protected = scope["type"] == "http" and scope["path"] not in PUBLIC_PATHS
        if protected and not self._authorized(scope):
            await _send_error(
                send,
                401,
                "header.authorization",
                "missing or wrong API key: send 'Authorization: Bearer <key>'",
                {"WWW-Authenticate": 'Bearer realm="layertm"'},
            )
            return
        await self.app(scope, receive, send)


class BodyLimitMiddleware:
    """413 for a request body over ``max_bytes``, decided on the raw bytes before parsing.

    A declared ``Content-Length`` over the limit is refused without reading the body. Otherwise
    (including chunked bodies, which declare no length) the body is read and counted chunk by
    chunk and refused as soon as it passes the limit; a body within the limit is then replayed
    to the application, so that at most ``max_bytes`` are ever buffered.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = None
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await _send_error(send, 400, "header.content-length", "must be an integer")
                    return
        too_large = f"the request body is larger than {self.max_bytes} bytes: limit max_body_bytes"
        if declared is not None and declared > self.max_bytes:
            await _send_error(send, 413, "body", too_large)
            return

        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await _send_error(send, 413, "body", too_large)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: wait for the disconnect, as usual

        await self.app(scope, replay, send)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = list(exc.errors())
    # Not JSON at all: the CLI's message (line and column, a trailing comma named).
    malformed = malformed_json_problems(errors, exc.body)
    if malformed is not None:
        return error_response(400, malformed)
    if not _is_json(request):
        return error_response(
            415,
            [{"loc": "header.content-type", "msg": "the body must be JSON (application/json)"}],
        )
    return error_response(422, problems_from_errors(errors))


def _is_json(request: Request) -> bool:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if request.method in ("GET", "HEAD", "DELETE", "OPTIONS"):
        return True
    structured = ctype.startswith("application/") and ctype.endswith("+json")
    return ctype == "application/json" or structured


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    loc = "body" if exc.status_code == 400 else "request"
    return error_response(exc.status_code, [{"loc": loc, "msg": str(exc.detail)}], exc.headers)


async def _problem_error(request: Request, exc: ProblemError) -> JSONResponse:
    return error_response(exc.status_code, exc.problems, getattr(exc, "headers", None))


class InternalErrorMiddleware:
    """An unexpected exception (a bug) becomes a logged 500, and the connection stays usable.

    Starlette's own last-resort handler answers 500 but re-raises, and uvicorn then closes the
    keep-alive connection, so the client's next request failed too. This middleware sits
    inside the others: it logs the traceback once and answers 500 without re-raising (or, if
    the answer had already started, leaves the connection to the server to close).
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception as exc:
            if started:
                raise
            detail = f"\n{exc}" if isinstance(exc, InternalError) else ""
            log.error(
                "unhandled error on %s %s%s",
                scope.get("method"),
                scope.get("path"),
                detail,
                exc_info=not isinstance(exc, InternalError),
            )
            await _send_error(send, 500, "server", "internal error")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("layertm")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0"


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to :meth:`Settings.from_env` (what ``layertm serve`` workers use).

    Returns
    -------
    FastAPI
        The application, wrapped in the metrics, API-key and body-limit middlewares.
    """
    settings = Settings.from_env() if settings is None else settings
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cpu = getattr(app.state, "cpu_pool", None)  # made before start-up (a test), or now
        if cpu is None or cpu.closed:  # a new pool for each start-up of the application
            cpu = app.state.cpu_pool = CpuPool.from_settings(settings)
        if settings.warm_up:
            await anyio.to_thread.run_sync(cpu.start)
        # USD and MaterialX live in the CPU slots (the worker itself never imports them)
        versions = await cpu.run(library_versions, (), STARTUP_SECONDS, quick=True)
        app.state.worker = {"pid": os.getpid(), **versions}
        app.state.ready = True
        log.info("layertm worker %s ready: %s", os.getpid(), app.state.worker)
        yield
        app.state.ready = False
        cpu.close()

    app = FastAPI(
        title="layertm",
        version=_version(),
        summary="Layered materials (coats, media, conductor base) as GGX lobe mixtures, "
        "exported to USD and MaterialX.",
        description=(
            "Every body is JSON; every error answer is `{\"detail\": [{\"loc\", \"msg\"}]}` "
            "with one entry per problem. With `LAYERTM_API_KEY` set on the server, send "
            "`Authorization: Bearer <key>` (not needed for `/healthz`, `/docs` and "
            "`/openapi.json`)."
        ),
        lifespan=lifespan,
        # the interactive docs are served by service.routes.docs (local assets, no CDN)
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.ready = False
    app.state.worker = {"pid": os.getpid()}
    for router in ROUTERS:
        app.include_router(router)

    # Starlette types every handler as taking an Exception; ours take the class they handle
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    app.add_exception_handler(ProblemError, _problem_error)  # type: ignore[arg-type]

    # add_middleware wraps: the last added is the outermost
    app.add_middleware(InternalErrorMiddleware)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.limits.max_body_bytes)
    if settings.api_key:
        app.add_middleware(ApiKeyMiddleware, api_key=settings.api_key)
    paths = {getattr(r, "path", "") for r in app.routes}
    paths |= {getattr(r, "path", "") for router in ROUTERS for r in router.routes}
    app.add_middleware(MetricsMiddleware, metrics=metrics, known_paths=paths)
    return app
