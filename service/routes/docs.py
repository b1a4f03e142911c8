"""``GET /docs``: the interactive API documentation (Swagger UI), served with no internet access.

FastAPI's own docs page loads Swagger UI's script and style sheet from a CDN, so it is blank on
the offline networks where studios run such services; the application turns it off
(``FastAPI(docs_url=None, redoc_url=None)``) and this router serves the same page with the files
from the ``fastapi-offline`` package (Swagger UI's release files, MIT licence), below
``/docs/assets/``. The page reads the schema from ``/openapi.json``.

With an API key set, :data:`DOCS_PUBLIC_PATHS` (this page, its assets and ``/openapi.json``)
need no key: the API's description is no secret (it is the published code's), and a page that
cannot read its schema shows nothing. Every ``/v1`` route and ``/metrics`` stay protected; the
page's "Try it out" then needs the key (``Authorization: Bearer <key>``).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

__all__ = ["ASSETS", "DOCS_PUBLIC_PATHS", "router"]

router = APIRouter(include_in_schema=False)

#: The page's files (name -> media type), from the package that ships Swagger UI for offline use.
ASSETS = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "favicon.png": "image/png",
}
_ASSET_URL = "/docs/assets/"
#: Paths answered without the API key (see the module docstring).
DOCS_PUBLIC_PATHS = frozenset({"/docs", "/openapi.json", *(_ASSET_URL + name for name in ASSETS)})


def _asset_dir() -> Path:
    import fastapi_offline  # imported here: the service starts even where the docs cannot

    return Path(fastapi_offline.__file__).parent / "static"


@router.get("/docs")
async def docs(request: Request) -> HTMLResponse:
    """Swagger UI for ``/openapi.json``, with every asset from this service."""
    root = request.scope.get("root_path", "")
    return get_swagger_ui_html(
        openapi_url=f"{root}{request.app.openapi_url}",
        title=f"{request.app.title} - API docs",
        swagger_js_url=f"{root}{_ASSET_URL}swagger-ui-bundle.js",
        swagger_css_url=f"{root}{_ASSET_URL}swagger-ui.css",
        swagger_favicon_url=f"{root}{_ASSET_URL}favicon.png",
    )


@router.get(_ASSET_URL + "{name}")
async def asset(name: str) -> FileResponse:
    """One of :data:`ASSETS` (any other name is a 404: no path reaches another file)."""
    if name not in ASSETS:
        raise HTTPException(status_code=404, detail=f"no docs asset {name!r}")
    return FileResponse(
        _asset_dir() / name,
        media_type=ASSETS[name],
        headers={"Cache-Control": "public, max-age=86400"},
    )
