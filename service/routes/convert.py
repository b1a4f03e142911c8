"""``POST /v1/convert``: a stack in, a USD (usda, usdc) or MaterialX (mtlx) file out.

``target`` (lobes or openpbr) and ``materialx`` (the oldest release to read it) are the CLI's
``--target`` and ``--materialx``, checked by ``service.operations.convert.check_options``.

The answer's media type is the exporter's for the format (``usd_export.MEDIA_TYPES``, where each
choice is explained): ``model/vnd.usda`` (registered, without parameters, so no ``charset``),
``application/octet-stream`` for the unregistered binary crate encoding (the ``.usdc`` filename
tells a client what it is) and ``application/xml`` for MaterialX.

The ``Content-Disposition`` filename is the material name as sanitised by the exporter (USD
prim-name characters only), so no request can put a path or a quote into the header.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Literal

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import Field, StrictBool, model_validator
from pydantic_core import PydanticCustomError

from service.operations.convert import (
    DEFAULT_TARGET,
    FORMATS,
    MATERIALX_VERSIONS,
    MEDIA_TYPES,
    TARGETS,
    check_options,
    convert_stack,
)
from service.operations.defaults import DEFAULT_MAX_LOBES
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
from service.schema import Integer, StackSpec

router = APIRouter(tags=["conversion"])

#: The export formats, from the exporter's table (a ``str`` for the type checker, which cannot
#: read a ``Literal`` built at run time).
if TYPE_CHECKING:
    Format = str
    Target = str
    MaterialX = str
else:
    Format = Literal[FORMATS]
    Target = Literal[TARGETS]
    MaterialX = Literal[MATERIALX_VERSIONS]


class ConvertRequest(RequestModel):
    """A stack and the file format to export it to."""

    stack: StackSpec
    format: Format = Field("usda", description="usda (USD text), usdc (USD binary) or mtlx.")
    max_lobes: Integer = Field(
        DEFAULT_MAX_LOBES,
        ge=1,
        le=LIMITS.max_lobes,
        description=f"At most this many GGX lobes in the material (1 to {LIMITS.max_lobes}); "
                    "a bare conductor is written as 2 lobes of its roughness, and 1 keeps one.",
    )
    model: Model = Field(
        DEFAULT_MODEL,
        description="Model whose lobes are exported (recorded in the material's provenance). "
        + MODEL_DESCRIPTION,
    )
    target: Target = Field(
        DEFAULT_TARGET,
        description="lobes (default): a network of MaterialX BSDF nodes that follows the stack, "
        "the closest to the model; openpbr: one open_pbr_surface (metal base, coat, fuzz) fitted "
        "to the model, for renderers that read only uber-shaders (MaterialX 1.39 or later; "
        "max_lobes does not apply to it and is ignored).",
    )
    materialx: MaterialX | None = Field(
        None,
        description="Oldest MaterialX release that must read the file. Default: "
        f"{check_options(DEFAULT_TARGET, None)} for lobes (portable: loads in MaterialX 1.38.10 "
        f"and every 1.39.x), {check_options('openpbr', None)} for openpbr, which 1.38 cannot "
        "read. 1.39.5 allows retroreflective lobes.",
    )
    view_scale: StrictBool = Field(
        True,
        description="lobes target: multiply the network by colour curves of N.V (MaterialX "
        "viewdirection) so that its albedo follows the model's at every viewing angle; false "
        "writes the tree of lobes alone (up to ~0.1 off near grazing). Ignored by openpbr.",
    )
    view_roughness: StrictBool = Field(
        True,
        description="lobes target, with view_scale: a lobe whose model roughness changes with "
        "the viewing angle (light through a rough coat widens towards grazing) gets a roughness "
        "curve of N.V; false keeps one roughness per lobe (fewer nodes, a less faithful BRDF). "
        "Ignored by openpbr.",
    )
    energy_curves: StrictBool = Field(
        True,
        description="lobes target, with view_scale: each lobe of a sum of two or more gets a "
        "grey curve of N.V of its own that brings its albedo over the viewing angle to its "
        "model lobes' (light under a medium); false leaves them out (about 50 fewer nodes, a "
        "less faithful BRDF). Ignored by openpbr.",
    )

    @model_validator(mode="after")
    def _target_options(self) -> ConvertRequest:
        """``materialx`` must suit ``target`` (a rule JSON Schema cannot state: 422 naming it)."""
        try:
            check_options(self.target, self.materialx)
        except ValueError as e:
            msg = f"with target {self.target}: {str(e).split(': ', 1)[1]}"
            raise PydanticCustomError(
                "layertm_rule", "{summary}",
                {"summary": f"materialx: {msg}", "problems": [("materialx", msg)]},
            ) from None
        return self


def safe_filename(name: str, ext: str) -> str:
    """``<name>.<ext>`` with only ``[A-Za-z0-9_.-]`` (the exporter's name is already a prim name;
    this second pass guarantees a safe header whatever it returns)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")[:100] or "material"
    return f"{stem}.{ext}"


@router.post(
    "/v1/convert",
    summary="Export a stack to USD or MaterialX",
    response_class=Response,
    responses={
        200: {
            "description": "The file; `Content-Disposition` names it.",
            "content": {
                t: {"schema": {"type": "string", "format": "binary"}} for t in MEDIA_TYPES.values()
            },
        },
        **ERROR_RESPONSES,
    },
)
async def convert(body: ConvertRequest, request: Request) -> Response:
    """The stack (its `model`, default tmx) fitted to MaterialX nodes of `target` (a lobe network,
    or one open_pbr_surface) as a file: a UsdShade material (usda/usdc, with a preview sphere)
    or a MaterialX document (mtlx)."""
    stack = core_stack(body.stack, body.model)
    data, name = await run_cpu(
        request, convert_stack, stack, body.format, body.max_lobes, body.model, body.target,
        body.materialx, body.view_scale, body.view_roughness, body.energy_curves,
    )
    filename = safe_filename(name, body.format)
    return Response(
        data,
        media_type=MEDIA_TYPES[body.format],
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )
