"""``POST /v1/convert``: a stack in, a USD (usda, usdc) or MaterialX (mtlx) file out.

Media types (checked against the IANA registry):

* ``usda`` -> ``model/vnd.usda``: registered with IANA by Pixar (2022-09-19) for the UTF-8
  text encoding of USD; the registration defines no parameters, so no ``charset``.
* ``usdc`` -> ``application/octet-stream``: IANA has no registration for the binary crate
  encoding (``model/vnd.usdz+zip`` is the zip package, a different format), so the generic
  binary type of RFC 2046; the ``.usdc`` filename tells a client what it is.
* ``mtlx`` -> ``application/xml``: MaterialX documents are XML and no MaterialX type is
  registered; RFC 7303 ``application/xml`` (not an unregistered ``x-`` type, RFC 6648).

The ``Content-Disposition`` filename is the material name as sanitised by the exporter (USD
prim-name characters only), so no request can put a path or a quote into the header.
"""

from __future__ import annotations

import re
from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import Field

import usd_export
from service.routes._common import (
    DEFAULT_MODEL,
    ERROR_RESPONSES,
    LIMITS,
    MODEL_DESCRIPTION,
    Model,
    RequestModel,
    core_stack,
    run_cpu,
)
from service.schema import StackSpec

router = APIRouter(tags=["conversion"])

Format = Literal["usda", "usdc", "mtlx"]

#: One table for the exporter and the service (reasons in ``usd_export.MEDIA_TYPES``).
MEDIA_TYPES: dict[str, str] = usd_export.MEDIA_TYPES


class ConvertRequest(RequestModel):
    """A stack and the file format to export it to."""

    stack: StackSpec
    format: Format = Field("usda", description="usda (USD text), usdc (USD binary) or mtlx.")
    max_lobes: int = Field(
        8,
        ge=1,
        le=LIMITS.max_lobes,
        strict=True,
        description=f"At most this many GGX lobes in the material (1 to {LIMITS.max_lobes}).",
    )
    model: Model = Field(
        DEFAULT_MODEL,
        description="Model whose lobes are exported (recorded in the material's provenance). "
        + MODEL_DESCRIPTION,
    )


def safe_filename(name: str, ext: str) -> str:
    """``<name>.<ext>`` with only ``[A-Za-z0-9_.-]`` (the exporter's name is already a prim name;
    this second pass guarantees a safe header whatever it returns)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")[:100] or "material"
    return f"{stem}.{ext}"


def _convert(
    stack: object, fmt: str, max_lobes: int, model: str = DEFAULT_MODEL
) -> tuple[bytes, str]:
    import usd_export

    result = usd_export.convert([stack], fmt, max_lobes=max_lobes, model=model)
    return result.data, result.materials[0].name


def warm_up() -> None:
    """Convert one small stack to every format (first stage, schema registry, libraries)."""
    import tm_core

    stack = tm_core.Stack(
        layers=(tm_core.Dielectric(1.5, 0.1), tm_core.Conductor(0.2, 3.0, 0.1)), name="warm_up"
    )
    for fmt in MEDIA_TYPES:
        _convert(stack, fmt, 4)


@router.post(
    "/v1/convert",
    summary="Export a stack to USD or MaterialX",
    response_class=Response,
    responses={
        200: {
            "description": "The file; `Content-Disposition` names it.",
            "content": {t: {"schema": {"type": "string", "format": "binary"}} for t in MEDIA_TYPES.values()},
        },
        **ERROR_RESPONSES,
    },
)
async def convert(body: ConvertRequest, request: Request) -> Response:
    """The stack's GGX lobe mixture (of `model`, default tmx) as a file: a UsdShade material
    (usda/usdc, with a preview sphere) or a MaterialX document (mtlx)."""
    stack = core_stack(body.stack, body.model)
    data, name = await run_cpu(request, _convert, stack, body.format, body.max_lobes, body.model)
    filename = safe_filename(name, body.format)
    return Response(
        data,
        media_type=MEDIA_TYPES[body.format],
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )
