"""``GET /v1/presets``: the conductor presets a stack can name as ``"material"``."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.operations.presets import presets_json

router = APIRouter(tags=["data"])

#: An RGB triple in an answer (a list of 3: schemathesis misreads nested tuple schemas).
RGB = Annotated[list[float], Field(min_length=3, max_length=3)]


class Preset(BaseModel):
    """One conductor's absolute complex index in the R, G, B bands."""

    ior: RGB = Field(description="Real part n per band.")
    k: RGB = Field(description="Extinction coefficient k per band.")
    source: str = Field(description="Where the constants come from.")


class Presets(BaseModel):
    """The bands' wavelengths and every preset by name."""

    wavelengths_nm: RGB = Field(description="Wavelengths of the R, G, B bands, nm.")
    presets: dict[str, Preset]


@router.get("/v1/presets", summary="Conductor presets", response_model=Presets)
async def presets() -> JSONResponse:
    """Absolute complex indices (n, k) of the conductor presets, in the R, G, B bands, with
    their sources. Use one as ``{"type": "conductor", "material": "gold"}``."""
    return JSONResponse(presets_json())
