"""One router per resource of the HTTP service; :data:`ROUTERS` lists them in OpenAPI order
(the last, :mod:`service.routes.docs`, serves the interactive docs and is not in the schema)."""

from __future__ import annotations

from fastapi import APIRouter

from service.routes import (
    albedo,
    brdf,
    convert,
    docs,
    health,
    lobes,
    metrics,
    presets,
    preview,
)

__all__ = ["ROUTERS"]

ROUTERS: tuple[APIRouter, ...] = (
    convert.router,
    lobes.router,
    albedo.router,
    brdf.router,
    preview.router,
    presets.router,
    health.router,
    metrics.router,
    docs.router,
)
