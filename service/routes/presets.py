"""``GET /v1/presets``: the conductor presets a stack can name as ``"material"``."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.operations.presets import presets_json

router = APIRouter(tags=["data"])


@router.get("/v1/presets", summary="Conductor presets")
async def presets() -> JSONResponse:
    """Absolute complex indices (n, k) of the conductor presets, in the R, G, B bands, with
    their sources. Use one as ``{"type": "conductor", "material": "gold"}``."""
    return JSONResponse(presets_json())
